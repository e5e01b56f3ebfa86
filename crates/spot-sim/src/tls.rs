//! The served robot's TLS identity: a throw-away certificate authority and
//! a server certificate for `*.spot.robot` signed by it, made with `rcgen`
//! at start-up (no `openssl` binary needed). Spot clients connect by
//! authority name (`auth.spot.robot`, `api.spot.robot`, …) with that name as
//! the TLS server name, so one wildcard certificate serves them all.

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SanType,
};

/// Why the TLS identity could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// Certificate generation failed.
    #[error("certificate generation: {0}")]
    Generate(#[from] rcgen::Error),
    /// The certificate folder could not be written.
    #[error("{path}: {source}")]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// A test CA and the server certificate it signed, PEM-encoded.
#[derive(Debug, Clone)]
pub struct TlsIdentity {
    /// The CA certificate clients trust (`ca.pem`).
    pub ca_pem: String,
    /// The server certificate (`*.spot.robot`, `localhost`, `127.0.0.1`).
    pub cert_pem: String,
    /// The server's private key.
    pub key_pem: String,
}

impl TlsIdentity {
    /// Generates a fresh CA and server certificate.
    pub fn generate() -> Result<Self, TlsError> {
        let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
        ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        ca_params
            .distinguished_name
            .push(DnType::CommonName, "kitpick simulated Spot test CA");
        ca_params.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        let ca_key = KeyPair::generate()?;
        let ca_cert = ca_params.self_signed(&ca_key)?;
        let issuer = Issuer::new(ca_params, ca_key);

        let mut params = CertificateParams::new(vec![
            "*.spot.robot".to_string(),
            "spot.robot".to_string(),
            "localhost".to_string(),
        ])?;
        params
            .subject_alt_names
            .push(SanType::IpAddress(std::net::Ipv4Addr::LOCALHOST.into()));
        params
            .distinguished_name
            .push(DnType::CommonName, "*.spot.robot");
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &issuer)?;
        Ok(Self {
            ca_pem: ca_cert.pem(),
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        })
    }

    /// Writes `ca.pem` (and the server's `server.pem`/`server.key`) into `dir`,
    /// creating it; returns the path of `ca.pem`.
    pub fn write_to(&self, dir: &Path) -> Result<PathBuf, TlsError> {
        let err = |path: &Path| {
            let path = path.to_path_buf();
            move |source| TlsError::Write { path, source }
        };
        std::fs::create_dir_all(dir).map_err(err(dir))?;
        let ca = dir.join("ca.pem");
        std::fs::write(&ca, &self.ca_pem).map_err(err(&ca))?;
        let cert = dir.join("server.pem");
        std::fs::write(&cert, &self.cert_pem).map_err(err(&cert))?;
        let key = dir.join("server.key");
        write_private(&key, &self.key_pem).map_err(err(&key))?;
        Ok(ca)
    }
}

#[cfg(unix)]
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    f.write_all(text.as_bytes())
}

#[cfg(not(unix))]
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    std::fs::write(path, text)
}
