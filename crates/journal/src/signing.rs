//! The robot's signing key: every record's hash is signed with Ed25519, so
//! a journal rewritten by anyone without the key (re-chained after dropping
//! the triggers, evidence swapped with its hash) no longer verifies against
//! the robot's public key. The key is kept outside the journal's folder, in
//! a file of its own readable by its owner only.
//!
//! Files: the secret key is its 32-byte Ed25519 seed, raw; a public key file
//! (what an auditor is given) is the 64 hex digits of the public key, as
//! `kitpick journal public-key` prints it.

use ed25519_dalek::{Signature, Signer, SigningKey, Verifier, VerifyingKey};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// What is signed: a domain tag and the record's hash (hex), so a
/// signature over a record can never be taken for one over anything else.
fn message(hash: &str) -> Vec<u8> {
    let mut m = b"kitpick-journal-record-v1\0".to_vec();
    m.extend_from_slice(hash.as_bytes());
    m
}

/// A key file that cannot be read, written or understood.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be read or written.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The key file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a key in either format.
    #[error("{}: {why}", path.display())]
    Format {
        /// The key file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
}

/// The robot's secret signing key.
pub struct RobotKey {
    key: SigningKey,
    path: PathBuf,
}

impl std::fmt::Debug for RobotKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never the secret.
        write!(
            f,
            "RobotKey({}, {})",
            self.path.display(),
            self.public().fingerprint()
        )
    }
}

impl RobotKey {
    /// Reads the secret key at `path`, or creates a new random one there
    /// (mode 0600, its folder 0700 when created) on first use.
    pub fn load_or_create(path: &Path) -> Result<Self, KeyError> {
        if path.exists() {
            return Self::load(path);
        }
        let io = |what| {
            move |source| KeyError::Io {
                path: path.to_path_buf(),
                what,
                source,
            }
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            let mut b = std::fs::DirBuilder::new();
            b.recursive(true);
            #[cfg(unix)]
            std::os::unix::fs::DirBuilderExt::mode(&mut b, 0o700);
            b.create(dir)
                .map_err(io("cannot create the key's folder"))?;
        }
        let mut seed = [0u8; 32];
        rand::RngCore::fill_bytes(&mut rand::rngs::OsRng, &mut seed);
        // Written complete under a temporary name, then linked into place:
        // a robot started twice at once ends up with one key, never half a file.
        let nonce = rand::RngCore::next_u64(&mut rand::rngs::OsRng);
        let tmp = path.with_extension(format!("tmp-{}-{nonce:x}", std::process::id()));
        let mut o = std::fs::OpenOptions::new();
        o.write(true).create(true).truncate(true);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::mode(&mut o, 0o600);
        let write = || -> std::io::Result<()> {
            let mut f = o.open(&tmp)?;
            std::io::Write::write_all(&mut f, &seed)?;
            f.sync_all()
        };
        write().map_err(io("cannot write the key"))?;
        let linked = std::fs::hard_link(&tmp, path);
        let _ = std::fs::remove_file(&tmp);
        match linked {
            Ok(()) => Ok(Self {
                key: SigningKey::from_bytes(&seed),
                path: path.to_path_buf(),
            }),
            // Someone else created it first: theirs is the key.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Self::load(path),
            Err(e) => Err(KeyError::Io {
                path: path.to_path_buf(),
                what: "cannot create the key",
                source: e,
            }),
        }
    }

    /// Reads the secret key at `path` (32 raw bytes).
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        let bytes = std::fs::read(path).map_err(|source| KeyError::Io {
            path: path.to_path_buf(),
            what: "cannot read the signing key",
            source,
        })?;
        let seed: [u8; 32] = bytes.as_slice().try_into().map_err(|_| KeyError::Format {
            path: path.to_path_buf(),
            why: format!(
                "not a kitpick signing key (32 bytes expected, {} found)",
                bytes.len()
            ),
        })?;
        Ok(Self {
            key: SigningKey::from_bytes(&seed),
            path: path.to_path_buf(),
        })
    }

    /// The key file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The public part.
    pub fn public(&self) -> PublicKey {
        PublicKey(self.key.verifying_key())
    }

    /// The signature of a record hash, hex.
    pub fn sign(&self, hash: &str) -> String {
        crate::hex(&self.key.sign(&message(hash)).to_bytes())
    }
}

/// A public key that signatures are checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PublicKey(VerifyingKey);

impl PublicKey {
    /// The key as 64 hex digits.
    pub fn hex(&self) -> String {
        crate::hex(self.0.as_bytes())
    }

    /// A short name of the key: the first 16 hex digits of its SHA-256.
    pub fn fingerprint(&self) -> String {
        crate::hex(&Sha256::digest(self.0.as_bytes())[..8])
    }

    /// Parses 64 hex digits.
    pub fn from_hex(s: &str) -> Option<Self> {
        let s = s.trim();
        if s.len() != 64 || !s.is_ascii() {
            return None;
        }
        let mut b = [0u8; 32];
        for (k, out) in b.iter_mut().enumerate() {
            *out = u8::from_str_radix(&s[2 * k..2 * k + 2], 16).ok()?;
        }
        VerifyingKey::from_bytes(&b).ok().map(PublicKey)
    }

    /// Reads a trusted key: a public key file (64 hex digits) or a secret
    /// key file (32 bytes; its public part is used).
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        let bytes = std::fs::read(path).map_err(|source| KeyError::Io {
            path: path.to_path_buf(),
            what: "cannot read the key",
            source,
        })?;
        if bytes.len() == 32 {
            return Ok(RobotKey::load(path)?.public());
        }
        std::str::from_utf8(&bytes)
            .ok()
            .and_then(PublicKey::from_hex)
            .ok_or_else(|| KeyError::Format {
                path: path.to_path_buf(),
                why: "not a key (64 hex digits of an Ed25519 public key, or a 32-byte kitpick signing key)".into(),
            })
    }

    /// Whether `signature` (hex) is this key's over the record hash.
    pub fn verifies(&self, hash: &str, signature: &str) -> bool {
        let Some(bytes) = unhex(signature) else {
            return false;
        };
        let Ok(sig) = <[u8; 64]>::try_from(bytes.as_slice()) else {
            return false;
        };
        self.0
            .verify(&message(hash), &Signature::from_bytes(&sig))
            .is_ok()
    }
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) || !s.is_ascii() {
        return None;
    }
    (0..s.len() / 2)
        .map(|k| u8::from_str_radix(&s[2 * k..2 * k + 2], 16).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_is_created_once_owner_only_and_signs_what_its_public_part_verifies() {
        let d_dir = tempfile::Builder::new()
            .prefix("kitpick-key-")
            .tempdir()
            .unwrap();
        let d = d_dir.path();
        let p = d.join("cfg").join("robot.key");
        let k = RobotKey::load_or_create(&p).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&p).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let again = RobotKey::load_or_create(&p).unwrap();
        assert_eq!(k.public(), again.public(), "the same key on the next use");
        let sig = k.sign("abc");
        assert!(k.public().verifies("abc", &sig));
        assert!(!k.public().verifies("abd", &sig));
        let other = RobotKey::load_or_create(&d.join("other.key")).unwrap();
        assert!(!other.public().verifies("abc", &sig));
        // Public key files and secret key files both give the trusted key.
        let pubf = d.join("robot.pub");
        std::fs::write(&pubf, format!("{}\n", k.public().hex())).unwrap();
        assert_eq!(PublicKey::from_file(&pubf).unwrap(), k.public());
        assert_eq!(PublicKey::from_file(&p).unwrap(), k.public());
        std::fs::write(&pubf, "not a key").unwrap();
        assert!(PublicKey::from_file(&pubf).is_err());
        assert_eq!(k.public().fingerprint().len(), 16);
    }

    #[test]
    fn robots_started_at_once_end_up_with_one_key() {
        let d_dir = tempfile::Builder::new()
            .prefix("kitpick-key-race-")
            .tempdir()
            .unwrap();
        let d = d_dir.path();
        let p = d.join("robot.key");
        let keys: Vec<PublicKey> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..8)
                .map(|_| s.spawn(|| RobotKey::load_or_create(&p).unwrap().public()))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(keys.iter().all(|k| *k == keys[0]), "one key for all");
        assert_eq!(RobotKey::load(&p).unwrap().public(), keys[0]);
        let left: Vec<_> = std::fs::read_dir(d).unwrap().collect();
        assert_eq!(left.len(), 1, "no temporary files left");
    }
}
