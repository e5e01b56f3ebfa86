//! `spot://HOST[:PORT]` robot addresses.

/// Spot's gRPC port (all services behind one TLS port).
pub const DEFAULT_PORT: u16 = 443;

/// A robot address.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SpotUrl {
    /// Host name or IP address.
    pub host: String,
    /// TCP port.
    pub port: u16,
}

/// Why a robot address is not one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("'{given}' is not a robot address (spot://HOST[:PORT]): {why}")]
pub struct UrlError {
    /// What was given.
    pub given: String,
    /// What is wrong.
    pub why: &'static str,
}

impl std::str::FromStr for SpotUrl {
    type Err = UrlError;
    fn from_str(s: &str) -> Result<Self, UrlError> {
        let err = |why| UrlError {
            given: s.to_string(),
            why,
        };
        let rest = s
            .strip_prefix("spot://")
            .ok_or_else(|| err("it must start with spot://"))?;
        let rest = rest.trim_end_matches('/');
        if rest.is_empty() {
            return Err(err("no host"));
        }
        // [v6]:port, host:port or host
        let (host, port) = if let Some(v6) = rest.strip_prefix('[') {
            let (h, tail) = v6.split_once(']').ok_or_else(|| err("unclosed '['"))?;
            (h, tail.strip_prefix(':'))
        } else {
            match rest.rsplit_once(':') {
                Some((h, p)) => (h, Some(p)),
                None => (rest, None),
            }
        };
        if host.is_empty() || host.contains(['/', ' ', '@']) {
            return Err(err("bad host"));
        }
        let port = match port {
            Some(p) => p
                .parse::<u16>()
                .ok()
                .filter(|p| *p > 0)
                .ok_or_else(|| err("bad port"))?,
            None => DEFAULT_PORT,
        };
        Ok(Self {
            host: host.to_string(),
            port,
        })
    }
}

impl SpotUrl {
    /// `host:port` for connecting (IPv6 in brackets).
    pub fn address(&self) -> String {
        if self.host.contains(':') {
            format!("[{}]:{}", self.host, self.port)
        } else {
            format!("{}:{}", self.host, self.port)
        }
    }
}

impl std::fmt::Display for SpotUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "spot://{}", self.address())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_hosts_and_ports() {
        let u: SpotUrl = "spot://192.168.80.3".parse().unwrap();
        assert_eq!((u.host.as_str(), u.port), ("192.168.80.3", 443));
        let u: SpotUrl = "spot://127.0.0.1:50051".parse().unwrap();
        assert_eq!(u.address(), "127.0.0.1:50051");
        let u: SpotUrl = "spot://[::1]:9".parse().unwrap();
        assert_eq!(u.address(), "[::1]:9");
        for bad in [
            "http://x",
            "spot://",
            "spot://h:0",
            "spot://h:99999",
            "spot://h:x",
            "spot://[::1",
        ] {
            assert!(bad.parse::<SpotUrl>().is_err(), "{bad}");
        }
    }
}
