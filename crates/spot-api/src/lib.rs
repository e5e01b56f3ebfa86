//! Boston Dynamics Spot's gRPC API (package `bosdyn.api`) for Rust: the
//! messages and the client and server stubs of the services kitpick uses,
//! generated at build time with tonic/prost from the descriptor set in
//! `third_party/bosdyn/spot_api.fds` (extracted unmodified from the pip
//! package `bosdyn-api` 5.2.0 by `tools/extract_spot_api.py`).
//!
//! The generated code is derived from Spot's API definitions and is under
//! the Boston Dynamics SDK License (`third_party/bosdyn/LICENSE`); the helpers
//! in this crate's own modules are Apache-2.0.

#![warn(missing_docs)]

pub mod client;
pub mod convert;
pub mod spot;

/// The generated `bosdyn.api` package.
#[allow(missing_docs, clippy::all, clippy::pedantic, rustdoc::all)]
pub mod bosdyn {
    pub mod api {
        tonic::include_proto!("bosdyn.api");
    }
}

pub use bosdyn::api;
