//! `[remote]`: the policy on another machine (`eatrd remote`, docs/remote.md).

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::validate::Problems;

/// Which end of the link this host is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RemoteSide {
    /// No remote link: the policy runs on this host (the default).
    #[default]
    Off,
    /// The robot: `eatrd up` runs the remote role instead of the policy, forwarding the
    /// policy's inputs to the policy host and its chunks back.
    Robot,
    /// The policy host: `eatrd up` runs only the remote role and the policy, which reads what
    /// the robot forwards.
    Policy,
}

impl RemoteSide {
    pub fn as_str(&self) -> &'static str {
        match self {
            RemoteSide::Off => "off",
            RemoteSide::Robot => "robot",
            RemoteSide::Policy => "policy",
        }
    }
}

/// How the stereo views travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RemoteViews {
    /// JPEG at `remote.jpeg_quality` (the default).
    #[default]
    Jpeg,
    /// Lossless PNG: the exact pixels, ~6x the bytes of JPEG.
    Png,
    /// The pixels as they are (1.8 MB a pair at 640x480): loopback only.
    Raw,
}

/// `[remote.tls]`: the link's certificates (Zenoh's TLS, mutual authentication). Required
/// for any endpoint outside loopback; relative paths are relative to the config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteTlsConfig {
    /// The certificate authority that signed both hosts' certificates (PEM).
    pub root_ca_certificate: PathBuf,
    /// This host's certificate (PEM), presented to the peer.
    pub certificate: PathBuf,
    /// This host's private key (PEM).
    pub private_key: PathBuf,
}

/// The remote link (`eatrd remote`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteConfig {
    #[serde(default)]
    pub side: RemoteSide,
    /// Zenoh endpoints this host listens on, e.g. `["tls/0.0.0.0:7447"]`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Zenoh endpoints of the peer this host connects to, e.g. `["tls/192.168.1.20:7447"]`;
    /// retried until the peer answers.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Key expressions start with this (both hosts must agree), e.g. `eatr/remote/...`.
    #[serde(default = "default_key_prefix")]
    pub key_prefix: String,
    #[serde(default)]
    pub views: RemoteViews,
    /// JPEG quality of the views (1..=100).
    #[serde(default = "default_jpeg_quality")]
    pub jpeg_quality: u8,
    /// Rate of the role's loop (forwarding what is new, republishing what arrived), in Hz:
    /// what it adds to the link's delay is at most one period, and a cycle that encodes or
    /// decodes a stereo pair must fit in one (~2 ms for two 320x240 JPEG views on a desktop
    /// core; lower it on a slow board, where `eatrctl status` counts the overruns).
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// Proprioceptive states forwarded per second (robot side), at most one a cycle (so at most
    /// `rate_hz`), in Hz: the policy reads one at each observation, so fewer save the link's
    /// bandwidth (33 joints: 736 bytes a state, 147 KB/s at 200 Hz) at the price of older
    /// states (`check-config` asks `policy.state_timeout_ms` to cover the period). Set the
    /// same on both hosts: the policy host checks its timeouts with it.
    #[serde(default = "default_state_hz")]
    pub state_hz: f64,
    /// Clock pings per second.
    #[serde(default = "default_ping_hz")]
    pub ping_hz: f64,
    /// No answer to a ping for this long: the peer is lost, in ms.
    #[serde(default = "default_peer_timeout_ms")]
    pub peer_timeout_ms: f64,
    /// The worst one-way delay the link is expected to have, in ms: `check-config` refuses
    /// the timeouts it would break (docs/remote.md, "Timeouts").
    #[serde(default = "default_link_delay_ms")]
    pub link_delay_ms: f64,
    #[serde(default)]
    pub tls: Option<RemoteTlsConfig>,
}

fn default_key_prefix() -> String {
    "eatr".to_string()
}
fn default_jpeg_quality() -> u8 {
    85
}
fn default_rate_hz() -> f64 {
    200.0
}
fn default_state_hz() -> f64 {
    200.0
}
fn default_ping_hz() -> f64 {
    10.0
}
fn default_peer_timeout_ms() -> f64 {
    500.0
}
fn default_link_delay_ms() -> f64 {
    10.0
}

impl Default for RemoteConfig {
    fn default() -> Self {
        Self {
            side: RemoteSide::Off,
            listen: Vec::new(),
            connect: Vec::new(),
            key_prefix: default_key_prefix(),
            views: RemoteViews::Jpeg,
            jpeg_quality: default_jpeg_quality(),
            rate_hz: default_rate_hz(),
            state_hz: default_state_hz(),
            ping_hz: default_ping_hz(),
            peer_timeout_ms: default_peer_timeout_ms(),
            link_delay_ms: default_link_delay_ms(),
            tls: None,
        }
    }
}

/// The role's loop rate, in Hz: fast enough to add little delay, slow enough to stay idle.
pub const REMOTE_RATE_HZ: (f64, f64) = (10.0, 2000.0);
/// States forwarded per second.
pub const REMOTE_STATE_HZ: (f64, f64) = (1.0, 2000.0);
/// Clock pings per second.
pub const REMOTE_PING_HZ: (f64, f64) = (0.1, 100.0);
/// The worst one-way link delay a config may declare, in ms (beyond it the chunks would be
/// older than the executor's horizon).
pub const REMOTE_LINK_DELAY_MS: (f64, f64) = (0.0, 1000.0);
/// Endpoints of one kind at most.
pub const MAX_REMOTE_ENDPOINTS: usize = 16;

/// The parts of a Zenoh endpoint `proto/host:port` that eatr uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint<'a> {
    pub protocol: &'a str,
    pub host: &'a str,
    pub port: u16,
}

impl<'a> Endpoint<'a> {
    /// Parses `tcp/HOST:PORT` or `tls/HOST:PORT` (HOST a name, an IPv4 address or `[IPv6]`).
    pub fn parse(text: &'a str) -> Result<Self, String> {
        let (protocol, address) = text.split_once('/').ok_or_else(|| {
            format!("{text:?} is not PROTOCOL/HOST:PORT (e.g. tls/192.168.1.20:7447)")
        })?;
        if !matches!(protocol, "tcp" | "tls") {
            return Err(format!(
                "{text:?}: protocol {protocol:?} is not one eatr builds with (tcp or tls)"
            ));
        }
        let (host, port) = address
            .rsplit_once(':')
            .ok_or_else(|| format!("{text:?} has no :PORT"))?;
        let port: u16 = port
            .parse()
            .map_err(|_| format!("{text:?}: port {port:?} is not in 0..=65535"))?;
        let bare = host.trim_start_matches('[').trim_end_matches(']');
        let host_ok = !bare.is_empty()
            && bare
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '_'));
        if !host_ok {
            return Err(format!(
                "{text:?}: host {host:?} is not a name or an address"
            ));
        }
        Ok(Self {
            protocol,
            host: bare,
            port,
        })
    }

    /// Whether the endpoint stays on this machine.
    pub fn is_loopback(&self) -> bool {
        self.host == "localhost"
            || self
                .host
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback())
    }
}

impl RemoteConfig {
    /// Problems of `[remote]`.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let remote = self;
        p.name("remote.key_prefix", &remote.key_prefix);
        if !(1..=100).contains(&remote.jpeg_quality) {
            p.push(
                "remote.jpeg_quality",
                format!("must be in 1..=100, got {}", remote.jpeg_quality),
            );
        }
        p.within("remote.rate_hz", remote.rate_hz, REMOTE_RATE_HZ, "Hz");
        p.within("remote.state_hz", remote.state_hz, REMOTE_STATE_HZ, "Hz");
        if remote.state_hz > remote.rate_hz {
            p.push(
                "remote.state_hz",
                format!(
                    "is {} Hz, above remote.rate_hz = {} Hz: the loop forwards at most one state a cycle; lower it or raise remote.rate_hz",
                    remote.state_hz, remote.rate_hz
                ),
            );
        }
        p.within("remote.ping_hz", remote.ping_hz, REMOTE_PING_HZ, "Hz");
        p.duration_ms("remote.peer_timeout_ms", remote.peer_timeout_ms);
        p.within(
            "remote.link_delay_ms",
            remote.link_delay_ms,
            REMOTE_LINK_DELAY_MS,
            "ms",
        );
        let mut outside_loopback = Vec::new();
        for (field, list) in [("listen", &remote.listen), ("connect", &remote.connect)] {
            if list.len() > MAX_REMOTE_ENDPOINTS {
                p.push(
                    format!("remote.{field}"),
                    format!(
                        "at most {MAX_REMOTE_ENDPOINTS} endpoints, got {}",
                        list.len()
                    ),
                );
            }
            for (i, text) in list.iter().enumerate() {
                match Endpoint::parse(text) {
                    Err(e) => p.push(format!("remote.{field}[{i}]"), e),
                    Ok(endpoint) => {
                        if endpoint.protocol == "tcp" && remote.tls.is_some() {
                            p.push(
                                format!("remote.{field}[{i}]"),
                                format!("{text:?} is plain tcp although [remote.tls] is set: use tls/{}:{}", endpoint.host, endpoint.port),
                            );
                        }
                        if endpoint.protocol == "tls" && remote.tls.is_none() {
                            p.push(
                                format!("remote.{field}[{i}]"),
                                format!("{text:?} needs [remote.tls] (its certificates)"),
                            );
                        }
                        if !endpoint.is_loopback() && endpoint.protocol == "tcp" {
                            outside_loopback.push(format!("remote.{field}[{i}]"));
                        }
                    }
                }
            }
        }
        for path in outside_loopback {
            p.push(
                path,
                "leaves this machine unauthenticated: outside loopback the link must be tls/ with [remote.tls]"
                    .to_string(),
            );
        }
        if remote.side != RemoteSide::Off && remote.listen.is_empty() && remote.connect.is_empty() {
            p.push(
                "remote.side",
                format!(
                    "is {:?} but neither remote.listen nor remote.connect names an endpoint",
                    remote.side.as_str()
                ),
            );
        }
        if remote.views == RemoteViews::Raw
            && remote
                .listen
                .iter()
                .chain(&remote.connect)
                .any(|e| Endpoint::parse(e).is_ok_and(|e| !e.is_loopback()))
        {
            p.push(
                "remote.views",
                "raw views are 1.8 MB a pair: use jpeg or png outside loopback".to_string(),
            );
        }
    }
}
