//! Certificates for the remote link's mutual TLS, made by the test (rcgen): a certificate
//! authority and the host certificates it signs, as PEM files, and the `[remote.tls]` table
//! that points at them.

use std::path::{Path, PathBuf};

/// A certificate authority whose certificate is `<dir>/<name>.pem`.
pub struct TestCa {
    params: rcgen::CertificateParams,
    key: rcgen::KeyPair,
    pem: PathBuf,
}

impl TestCa {
    pub fn new(dir: &Path, name: &str) -> Self {
        let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).expect("CA params");
        params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, name);
        let key = rcgen::KeyPair::generate().expect("CA key");
        let cert = params.self_signed(&key).expect("CA certificate");
        let pem = dir.join(format!("{name}.pem"));
        std::fs::write(&pem, cert.pem()).expect("write the CA certificate");
        Self { params, key, pem }
    }

    /// A certificate for `host` (an IP address: the name the peer verifies) and its key, as
    /// `<dir>/<name>.pem` and `.key`; returns the `[remote.tls]` table that uses them.
    pub fn issue(&self, dir: &Path, name: &str, host: &str) -> String {
        let params = rcgen::CertificateParams::new(vec![host.to_string()]).expect("host params");
        let key = rcgen::KeyPair::generate().expect("host key");
        let issuer = rcgen::Issuer::from_params(&self.params, &self.key);
        let cert = params.signed_by(&key, &issuer).expect("host certificate");
        let (cert_path, key_path) = (
            dir.join(format!("{name}.pem")),
            dir.join(format!("{name}.key")),
        );
        std::fs::write(&cert_path, cert.pem()).expect("write the certificate");
        std::fs::write(&key_path, key.serialize_pem()).expect("write the key");
        format!(
            "[remote.tls]\nroot_ca_certificate = \"{}\"\ncertificate = \"{}\"\nprivate_key = \"{}\"\n",
            self.pem.display(),
            cert_path.display(),
            key_path.display()
        )
    }
}
