//! HTTPS for `bws console` (`[console.tls]`): the certificate chain and key loaded with a
//! message naming the key and the file, and a listener for `axum::serve` that does each TLS
//! handshake in a task of its own (with a timeout), so a client that connects and says nothing
//! holds up no one else.

use anyhow::{anyhow, Context, Result};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::{TcpListener, TcpStream};
use tokio_rustls::server::TlsStream;
use tokio_rustls::TlsAcceptor;

/// How long a client may take over its handshake.
const HANDSHAKE: Duration = Duration::from_secs(10);

/// Handshakes done and waiting for `accept`.
const BACKLOG: usize = 64;

/// The TLS acceptor of `[console.tls]`: TLS 1.2 and 1.3 with rustls' aws-lc-rs provider (the one
/// zenoh and rerun link), HTTP/1.1 announced over ALPN.
pub fn acceptor(t: &bws_config::service::ConsoleTls) -> Result<TlsAcceptor> {
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&t.cert)
        .and_then(|it| it.collect::<Result<Vec<_>, _>>())
        .map_err(|e| anyhow!("console.tls.cert = {}: {e}", t.cert.display()))?;
    if certs.is_empty() {
        return Err(anyhow!(
            "console.tls.cert = {}: no certificate in the file",
            t.cert.display()
        ));
    }
    let key = PrivateKeyDer::from_pem_file(&t.key)
        .map_err(|e| anyhow!("console.tls.key = {}: {e}", t.key.display()))?;
    let provider = Arc::new(tokio_rustls::rustls::crypto::aws_lc_rs::default_provider());
    let mut config = tokio_rustls::rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("the TLS protocol versions")?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .with_context(|| {
            format!(
                "console.tls: the key {} does not fit the certificate {}",
                t.key.display(),
                t.cert.display()
            )
        })?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(config)))
}

/// A TCP listener whose connections arrive with their TLS handshake done.
pub struct TlsListener {
    done: tokio::sync::mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    local: SocketAddr,
}

impl TlsListener {
    /// Accepts on `tcp` in a task of its own, one more task per handshake.
    pub fn new(tcp: TcpListener, acceptor: TlsAcceptor) -> Result<Self> {
        let local = tcp.local_addr()?;
        let (tx, done) = tokio::sync::mpsc::channel(BACKLOG);
        tokio::spawn(async move {
            loop {
                let (stream, from) = match tcp.accept().await {
                    Ok(c) => c,
                    Err(e) => {
                        // Out of descriptors and the like: wait, as axum's own listener does.
                        tracing::warn!("console: accepting a connection: {e}");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let _ = stream.set_nodelay(true);
                let (acceptor, done) = (acceptor.clone(), tx.clone());
                tokio::spawn(async move {
                    match tokio::time::timeout(HANDSHAKE, acceptor.accept(stream)).await {
                        Ok(Ok(tls)) => {
                            let _ = done.send((tls, from)).await;
                        }
                        Ok(Err(e)) => tracing::info!("console: TLS handshake from {from}: {e}"),
                        Err(_) => tracing::info!("console: TLS handshake from {from} timed out"),
                    }
                });
                if tx.is_closed() {
                    return;
                }
            }
        });
        Ok(TlsListener { done, local })
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.done.recv().await {
            Some(c) => c,
            // The accepting task ended (the server is shutting down): no more connections.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        Ok(self.local)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tls(cert: &std::path::Path, key: &std::path::Path) -> bws_config::service::ConsoleTls {
        bws_config::service::ConsoleTls {
            cert: cert.to_path_buf(),
            key: key.to_path_buf(),
        }
    }

    #[test]
    fn missing_or_wrong_files_are_errors_naming_the_key_and_file() {
        let dir = std::env::temp_dir().join(format!("bws-console-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let missing = dir.join("nothing.pem");
        let e = acceptor(&tls(&missing, &missing))
            .err()
            .expect("missing")
            .to_string();
        assert!(
            e.starts_with("console.tls.cert") && e.contains("nothing.pem"),
            "{e}"
        );
        let not_pem = dir.join("text.pem");
        std::fs::write(&not_pem, "hello").expect("write");
        let e = acceptor(&tls(&not_pem, &not_pem))
            .err()
            .expect("no certificate")
            .to_string();
        assert!(e.starts_with("console.tls.cert"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
