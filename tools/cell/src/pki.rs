//! A certificate authority for a cell network's mutual TLS, made in
//! process: the tests and benchmarks make their own CA and node identities
//! with it. Operators make theirs with `recorder/dist/security/make-certs.sh`
//! (openssl); both write the same layout, `<dir>/ca.pem` and
//! `<dir>/<name>.{pem,key}`, which [`TlsFiles::in_dir`] reads.
//!
//! Every leaf certificate carries its name as the subject's common name
//! (the identity zenoh's access control matches on) and as a DNS name, plus
//! `localhost` and `127.0.0.1`, so that it serves as a server certificate
//! on loopback and as a client certificate alike.

use donkit_recorder::zconf::TlsFiles;
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose, SanType,
};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A certificate could not be made or written.
#[derive(Debug, Error)]
pub enum PkiError {
    /// rcgen refused the parameters.
    #[error("certificate `{name}`: {reason}")]
    Make {
        /// The certificate's name.
        name: String,
        /// rcgen's message.
        reason: String,
    },
    /// A PEM file could not be written.
    #[error("cannot write {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// A CA whose certificate is `<dir>/ca.pem`; it issues node identities into `dir`.
pub struct CellCa {
    dir: PathBuf,
    issuer: CertifiedIssuer<'static, KeyPair>,
}

fn write(path: PathBuf, text: &str) -> Result<(), PkiError> {
    std::fs::write(&path, text).map_err(|source| PkiError::Write { path, source })
}

fn make_err(name: &str) -> impl Fn(rcgen::Error) -> PkiError + '_ {
    move |e| PkiError::Make { name: name.to_owned(), reason: e.to_string() }
}

impl CellCa {
    /// A new CA called `ca_name`, written to `<dir>/ca.pem` (the directory is created).
    pub fn new(dir: &Path, ca_name: &str) -> Result<Self, PkiError> {
        std::fs::create_dir_all(dir).map_err(|source| PkiError::Write { path: dir.to_owned(), source })?;
        let mut params = CertificateParams::default();
        params.distinguished_name = DistinguishedName::new();
        params.distinguished_name.push(DnType::CommonName, ca_name);
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let key = KeyPair::generate().map_err(make_err(ca_name))?;
        let issuer = CertifiedIssuer::self_signed(params, key).map_err(make_err(ca_name))?;
        write(dir.join("ca.pem"), &issuer.pem())?;
        Ok(Self { dir: dir.to_owned(), issuer })
    }

    /// Issue the identity `name` (common name and DNS name), written to
    /// `<dir>/<name>.pem` and `<dir>/<name>.key`.
    pub fn issue(&self, name: &str) -> Result<TlsFiles, PkiError> {
        let err = make_err(name);
        let mut params = CertificateParams::new(vec![name.to_owned(), "localhost".to_owned()]).map_err(&err)?;
        params.subject_alt_names.push(SanType::IpAddress(std::net::Ipv4Addr::LOCALHOST.into()));
        params.distinguished_name = DistinguishedName::new();
        params.distinguished_name.push(DnType::CommonName, name);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let key = KeyPair::generate().map_err(&err)?;
        let cert = params.signed_by(&key, &self.issuer).map_err(&err)?;
        let files = TlsFiles::in_dir(&self.dir, name);
        write(files.cert.clone(), &cert.pem())?;
        write(files.key.clone(), &key.serialize_pem())?;
        Ok(files)
    }

    /// The directory the CA writes to.
    #[must_use]
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustls_pki_types::pem::PemObject as _;

    #[test]
    fn identities_are_signed_by_their_ca_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let ca = CellCa::new(dir.path(), "test cell CA").unwrap();
        let id = ca.issue("cell-controller").unwrap();
        let pem = std::fs::read_to_string(&id.cert).unwrap();
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
        assert!(std::fs::read_to_string(&id.key).unwrap().contains("PRIVATE KEY"));
        assert_eq!(id.ca, dir.path().join("ca.pem"));
        // The leaf verifies against the CA with rustls' own verifier.
        let ca_der = rustls_pki_types::CertificateDer::from_pem_file(&id.ca).unwrap();
        let leaf = rustls_pki_types::CertificateDer::from_pem_file(&id.cert).unwrap();
        let mut roots = rustls::RootCertStore::empty();
        roots.add(ca_der).unwrap();
        let provider = donkit_recorder::live::tls::provider();
        let verifier =
            rustls::server::WebPkiClientVerifier::builder_with_provider(roots.into(), provider).build().unwrap();
        let now = rustls_pki_types::UnixTime::now();
        verifier.verify_client_cert(&leaf, &[], now).unwrap();
        // Another CA's leaf does not.
        let other = CellCa::new(&dir.path().join("other"), "rogue CA").unwrap().issue("cell-controller").unwrap();
        let rogue = rustls_pki_types::CertificateDer::from_pem_file(&other.cert).unwrap();
        assert!(verifier.verify_client_cert(&rogue, &[], now).is_err());
    }
}
