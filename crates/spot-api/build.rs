//! Generates Spot's API from the descriptor set extracted by
//! `tools/extract_spot_api.py` (no `protoc` needed: the descriptors are
//! already parsed).

use prost::Message;

fn main() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../third_party/bosdyn/spot_api.fds"
    );
    println!("cargo:rerun-if-changed={path}");
    let bytes =
        std::fs::read(path).expect("third_party/bosdyn/spot_api.fds is part of the repository");
    let fds = prost_types::FileDescriptorSet::decode(bytes.as_slice())
        .expect("spot_api.fds is a FileDescriptorSet");
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // Services we serve only in part answer the rest with UNIMPLEMENTED,
        // as a robot without that feature does.
        .generate_default_stubs(true)
        .compile_fds(fds)
        .expect("Spot's API generates");
}
