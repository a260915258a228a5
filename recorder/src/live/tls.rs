//! TLS for the live view (feature `live`): the certificate and key the gate
//! serves `wss://` with, the token file clients must present, and a client
//! configuration that trusts one CA (the live client and the tests use it).
//!
//! rustls with the *ring* provider, the one zenoh's TLS transport links, so
//! the recorder carries one TLS stack.

use rustls::crypto::CryptoProvider;
use rustls_pki_types::pem::PemObject as _;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use std::path::Path;
use std::sync::Arc;
use thiserror::Error;

/// A certificate, key or token file that cannot be used.
#[derive(Debug, Error)]
pub enum TlsError {
    /// The TLS certificate, key or CA cannot be used.
    #[error("live view TLS: {}: {reason}", path.display())]
    Pem {
        /// The PEM file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The token file cannot be used.
    #[error("live view token {}: {reason}", path.display())]
    Token {
        /// The token file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
}

/// The *ring* crypto provider.
#[must_use]
#[allow(deprecated, reason = "zenoh's TLS transport links ring; aws-lc-rs would add a C and CMake build")]
pub fn provider() -> Arc<CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn tls_err(path: &Path, reason: impl std::fmt::Display) -> TlsError {
    TlsError::Pem { path: path.to_owned(), reason: reason.to_string() }
}

fn certs(path: &Path) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let certs = CertificateDer::pem_file_iter(path)
        .map_err(|e| tls_err(path, e))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| tls_err(path, e))?;
    if certs.is_empty() {
        return Err(tls_err(path, "no certificate (PEM `BEGIN CERTIFICATE`) in the file"));
    }
    Ok(certs)
}

/// A server configuration from a PEM certificate chain and its PEM key.
pub fn server_config(cert: &Path, key: &Path) -> Result<Arc<rustls::ServerConfig>, TlsError> {
    let chain = certs(cert)?;
    let key = PrivateKeyDer::from_pem_file(key).map_err(|e| tls_err(key, e))?;
    let config = rustls::ServerConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .map_err(|e| tls_err(cert, e))?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .map_err(|e| tls_err(cert, format!("the certificate and the key do not go together: {e}")))?;
    Ok(Arc::new(config))
}

/// A client configuration that trusts the CA certificates in `ca` (PEM).
pub fn client_config(ca: &Path) -> Result<Arc<rustls::ClientConfig>, TlsError> {
    let mut roots = rustls::RootCertStore::empty();
    for c in certs(ca)? {
        roots.add(c).map_err(|e| tls_err(ca, e))?;
    }
    let config = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .map_err(|e| tls_err(ca, e))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(Arc::new(config))
}

/// The characters a token may hold: URL-safe as they are, so that it goes
/// into a `?token=` query unescaped.
fn token_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '~' | '-')
}

/// The token in `path`: at least 16 characters of `[A-Za-z0-9._~-]`, surrounding whitespace ignored.
pub fn read_token(path: &Path) -> Result<String, TlsError> {
    let err = |reason: String| TlsError::Token { path: path.to_owned(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let token = text.trim();
    if token.len() < 16 {
        return Err(err(format!("{} characters; a token has at least 16", token.len())));
    }
    if let Some(c) = token.chars().find(|c| !token_char(*c)) {
        return Err(err(format!("`{}` is not one of A-Z a-z 0-9 . _ ~ -", c.escape_default())));
    }
    Ok(token.to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_long_enough_and_url_safe() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("token");
        std::fs::write(&f, "  0123456789abcdef-_.~\n").unwrap();
        assert_eq!(read_token(&f).unwrap(), "0123456789abcdef-_.~");
        std::fs::write(&f, "short").unwrap();
        assert!(read_token(&f).unwrap_err().to_string().contains("at least 16"));
        std::fs::write(&f, "0123456789abcdef&x=1").unwrap();
        let e = read_token(&f).unwrap_err().to_string();
        assert!(e.contains("`&`") && e.contains("token"), "{e}");
        let missing = read_token(&dir.path().join("none")).unwrap_err().to_string();
        assert!(missing.contains("none"), "{missing}");
        let e = server_config(&f, &f).unwrap_err().to_string();
        assert!(e.contains("no certificate") && e.contains("token"), "{e}");
    }
}
