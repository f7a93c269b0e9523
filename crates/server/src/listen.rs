//! The accept loop: hyper connections with the limits `axum::serve` does not set.
//!
//! - **Header and idle timeout**: a connection that does not send a complete request head within
//!   `header_timeout` (from its opening, or from the end of its previous response) is closed.
//!   Without it, sockets that never finish their headers (slowloris) were held forever.
//! - **Connection cap**: at most `max_connections` are served at once; further ones wait in the
//!   kernel's accept backlog until one closes, so file descriptors stay available for the data
//!   directory and the health checks of the connections that are served.
//! - **Shutdown deadline**: on SIGTERM/Ctrl-C the listener closes, in-flight requests may finish
//!   for `shutdown_grace`, and the connections still open after that are dropped, so one slow
//!   client cannot keep the process alive.
//!
//! And where to listen: `--addr HOST[:PORT]` (or `--host`, `--port`) read ([`parse_address`]),
//! the host resolved ([`resolve`]) and the first of its addresses that binds bound
//! ([`bind_first`]).

use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto::Builder;
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::Semaphore;

/// The host `serve` listens on when none is given.
pub const DEFAULT_HOST: &str = "127.0.0.1";
/// The port `serve` listens on when none is given.
pub const DEFAULT_PORT: u16 = 7878;

/// A listen address as written: a host (an IP address or a name) and maybe a port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostPort {
    pub host: String,
    pub port: Option<u16>,
}

/// Reads `HOST:PORT`, `HOST` (no port), `[IPV6]:PORT`, `[IPV6]` or a bare IPv6 address; HOST is
/// an IP address or a name (resolved later).
pub fn parse_address(spec: &str) -> Result<HostPort, String> {
    let s = spec.trim();
    if s.is_empty() {
        return Err("no address: give HOST[:PORT]".into());
    }
    if let Ok(a) = s.parse::<SocketAddr>() {
        return Ok(HostPort {
            host: a.ip().to_string(),
            port: Some(a.port()),
        });
    }
    if let Ok(ip) = s.parse::<IpAddr>() {
        return Ok(HostPort {
            host: ip.to_string(),
            port: None,
        });
    }
    if let Some(bracketed) = s.strip_prefix('[') {
        let (inner, rest) = bracketed
            .split_once(']')
            .ok_or_else(|| format!("{s:?}: an unclosed ["))?;
        let host = parse_host(inner)?;
        let port = match rest {
            "" => None,
            _ => Some(parse_port(
                rest.strip_prefix(':')
                    .ok_or_else(|| format!("{s:?}: expected [ADDRESS]:PORT"))?,
            )?),
        };
        return Ok(HostPort { host, port });
    }
    match s.rsplit_once(':') {
        Some((host, _)) if host.contains(':') => Err(format!(
            "{s:?}: an IPv6 address with a port is written [ADDRESS]:PORT"
        )),
        Some(("", _)) => Err(format!(
            "{s:?}: no host before the port (0.0.0.0 listens on every interface)"
        )),
        Some((host, port)) => Ok(HostPort {
            host: parse_host(host)?,
            port: Some(parse_port(port)?),
        }),
        None => Ok(HostPort {
            host: parse_host(s)?,
            port: None,
        }),
    }
}

/// A host alone: an IP address (an IPv6 one with or without brackets) or a name.
pub fn parse_host(host: &str) -> Result<String, String> {
    let h = host.trim();
    let h = h
        .strip_prefix('[')
        .and_then(|v| v.strip_suffix(']'))
        .unwrap_or(h);
    if h.is_empty() {
        return Err("no host: give an IP address or a name".into());
    }
    if h.contains(':') && h.parse::<IpAddr>().is_err() {
        return Err(format!(
            "{host:?} is not a host (an IP address or a name; the port goes apart)"
        ));
    }
    if h.contains(['/', ' ', '[', ']']) {
        return Err(format!("{host:?} is not a host (an IP address or a name)"));
    }
    Ok(h.to_string())
}

fn parse_port(port: &str) -> Result<u16, String> {
    port.trim()
        .parse::<u16>()
        .map_err(|_| format!("{port:?} is not a port (0 to 65535)"))
}

/// Every address `host` resolves to with `port`, in the resolver's order (an IP address is
/// itself); an error that says so when there is none.
pub fn resolve(host: &str, port: u16) -> Result<Vec<SocketAddr>, String> {
    use std::net::ToSocketAddrs;
    let addrs: Vec<SocketAddr> = (host, port)
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {host:?}: {e}"))?
        .collect();
    if addrs.is_empty() {
        return Err(format!("{host:?} resolves to no address"));
    }
    Ok(addrs)
}

/// Binds the first of `addrs` that can be bound (`localhost` may name `::1` first on a host
/// without IPv6); the first failure when none can.
pub async fn bind_first(addrs: &[SocketAddr]) -> std::io::Result<TcpListener> {
    let mut first_error = None;
    for a in addrs {
        match TcpListener::bind(a).await {
            Ok(l) => return Ok(l),
            Err(e) => {
                first_error.get_or_insert(std::io::Error::new(e.kind(), format!("{a}: {e}")));
            }
        }
    }
    Err(first_error.unwrap_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "no address to bind")
    }))
}

/// The limits of [`serve`].
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub header_timeout: Duration,
    pub max_connections: usize,
    pub shutdown_grace: Duration,
}

/// Serves `app` on `listener` until `shutdown` completes, then drains for at most the grace.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: Limits,
    shutdown: impl Future<Output = ()>,
) {
    let mut builder = Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .max_headers(crate::envelope::HYPER_MAX_HEADERS);
    builder
        .http2()
        .timer(TokioTimer::new())
        .keep_alive_interval(Some(limits.header_timeout))
        .keep_alive_timeout(limits.header_timeout);
    let graceful = GracefulShutdown::new();
    let slots = Arc::new(Semaphore::new(limits.max_connections.max(1)));
    let mut shutdown = std::pin::pin!(shutdown);
    let mut warned_full = false;
    loop {
        // A slot first: at the cap, connections stay in the backlog instead of being accepted.
        let slot = tokio::select! {
            s = slots.clone().acquire_owned() => match s {
                Ok(s) => s,
                Err(_) => break,
            },
            () = &mut shutdown => break,
        };
        if slots.available_permits() == 0 && !warned_full {
            tracing::warn!(
                "{} connections open (--max-connections): new ones wait until one closes",
                limits.max_connections
            );
            warned_full = true;
        } else if slots.available_permits() > limits.max_connections / 10 {
            warned_full = false;
        }
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of descriptors or a reset during the handshake: the listener is fine.
                    tracing::warn!("accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        let _ = stream.set_nodelay(true);
        let service = TowerToHyperService::new(app.clone());
        let conn = builder
            .serve_connection_with_upgrades(TokioIo::new(stream), service)
            .into_owned();
        let watched = graceful.watch(conn);
        tokio::spawn(async move {
            if let Err(e) = watched.await {
                tracing::debug!("connection from {peer}: {e}");
            }
            drop(slot);
        });
    }
    drop(listener);
    let open = graceful.count();
    if open > 0 {
        tracing::info!(
            "waiting up to {:.0} s for {open} open connection(s)",
            limits.shutdown_grace.as_secs_f64()
        );
    }
    if tokio::time::timeout(limits.shutdown_grace, graceful.shutdown())
        .await
        .is_err()
    {
        tracing::warn!(
            "connections still open after the {:.0} s shutdown grace are dropped",
            limits.shutdown_grace.as_secs_f64()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hp(host: &str, port: Option<u16>) -> HostPort {
        HostPort {
            host: host.into(),
            port,
        }
    }

    #[test]
    fn addresses_are_read_with_or_without_a_port() {
        let ok = |s: &str| parse_address(s).unwrap();
        assert_eq!(ok("127.0.0.1:0"), hp("127.0.0.1", Some(0)));
        assert_eq!(ok("0.0.0.0"), hp("0.0.0.0", None));
        assert_eq!(ok("localhost"), hp("localhost", None));
        assert_eq!(ok("localhost:7000"), hp("localhost", Some(7000)));
        assert_eq!(ok(" api-1.internal:80 "), hp("api-1.internal", Some(80)));
        assert_eq!(ok("[::1]:8080"), hp("::1", Some(8080)));
        assert_eq!(ok("[::1]"), hp("::1", None));
        assert_eq!(ok("::1"), hp("::1", None));
        for bad in [
            "",
            ":7878",
            "localhost:http",
            "localhost:70000",
            "::1:80x",
            "[::1",
            "a b",
        ] {
            assert!(parse_address(bad).is_err(), "{bad:?}");
        }
        assert_eq!(parse_host("[::1]").unwrap(), "::1");
        assert!(parse_host("localhost:80").is_err());
    }

    #[test]
    fn names_resolve_and_ip_addresses_are_themselves() {
        assert_eq!(
            resolve("127.0.0.1", 0).unwrap(),
            vec!["127.0.0.1:0".parse::<SocketAddr>().unwrap()]
        );
        let local = resolve("localhost", 9).unwrap();
        assert!(
            local.iter().all(|a| a.ip().is_loopback() && a.port() == 9),
            "{local:?}"
        );
    }
}
