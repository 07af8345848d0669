//! The transport under the MAVLink endpoint: a pseudo-terminal (the real
//! serial code path), a serial device, or UDP; and opening it from the
//! configuration.

use std::path::Path;

use super::args::SimArgs;
use crate::error::CliError;
use flight_link::pty::Pty;
use flight_link::read_fd;
use flight_settings::config::{AutopilotConfig, SimTransport, UdpPeer};

/// The opened transport and the URLs the pipeline reaches it by
/// (`link.url`, `link.command_url`; empty: the same link).
pub(super) struct Opened {
    pub(super) port: Port,
    pub(super) url: String,
    pub(super) command_url: String,
}

pub(super) enum Port {
    Pty(Pty),
    /// A device opened by path (`--device`).
    Device(flight_link::Link),
    /// The pty is gone (an `unplug` in progress).
    Unplugged,
    Udp {
        socket: std::net::UdpSocket,
        /// Where the streams go (None: no peer heard yet).
        remote: Option<std::net::SocketAddr>,
        policy: UdpPeer,
        /// Peer changes (a learning policy following a new sender).
        peer_changes: u64,
    },
}

impl Port {
    pub(super) fn fd(&self) -> i32 {
        use std::os::fd::AsRawFd;
        match self {
            Port::Pty(p) => p.master_fd(),
            Port::Device(l) => l.fd(),
            // poll ignores a negative descriptor: waits just time out.
            Port::Unplugged => -1,
            Port::Udp { socket, .. } => socket.as_raw_fd(),
        }
    }
    pub(super) fn write(&self, frame: &[u8]) -> std::io::Result<()> {
        match self {
            Port::Pty(p) => p.write(frame).map(|_| ()),
            Port::Device(l) => flight_link::write_fd(l.fd(), frame).map(|_| ()),
            Port::Unplugged => Err(std::io::Error::from(std::io::ErrorKind::NotConnected)),
            Port::Udp {
                socket,
                remote: Some(remote),
                ..
            } => socket.send_to(frame, remote).map(|_| ()),
            Port::Udp { remote: None, .. } => {
                Err(std::io::Error::from(std::io::ErrorKind::NotConnected))
            }
        }
    }
    pub(super) fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Port::Unplugged => Ok(0),
            Port::Pty(_) | Port::Device(_) => match read_fd(self.fd(), buf) {
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(0),
                // A pty whose every slave closed reads EIO: nobody is connected.
                Err(e) if e.raw_os_error() == Some(libc::EIO) => Ok(0),
                r => r,
            },
            Port::Udp {
                socket,
                remote,
                policy,
                peer_changes,
            } => match socket.recv_from(buf) {
                Ok((n, from)) => {
                    let follow = match policy {
                        UdpPeer::Fixed => false,
                        UdpPeer::LastSender => true,
                        UdpPeer::FirstSender => remote.is_none(),
                    };
                    if follow && *remote != Some(from) {
                        *remote = Some(from);
                        *peer_changes += 1;
                    }
                    Ok(n)
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(0),
                Err(e) => Err(e),
            },
        }
    }
}

/// The UART rate a pty or device reports (`autopilot.uart_baud`, 0: unpaced at 921600).
fn baud(ap: &AutopilotConfig) -> u32 {
    if ap.uart_baud == 0 {
        921_600
    } else {
        ap.uart_baud
    }
}

impl Opened {
    /// The transport `--device` or `autopilot.transport` names.
    pub(super) fn open(args: &SimArgs, ap: &AutopilotConfig) -> Result<Self, CliError> {
        match (&args.device, ap.transport) {
            (Some(dev), _) => Self::device(dev, ap),
            (None, SimTransport::Pty) => Self::pty(args.device_link.as_deref(), ap),
            (None, SimTransport::Udp) => Self::udp(ap),
        }
    }

    fn device(dev: &Path, ap: &AutopilotConfig) -> Result<Self, CliError> {
        let baud = baud(ap);
        let url = flight_link::LinkUrl::Serial {
            device: dev.to_path_buf(),
            baud,
        };
        let link =
            flight_link::Link::open(&url).map_err(|e| CliError::Usage(format!("--device: {e}")))?;
        Ok(Self {
            port: Port::Device(link),
            url: format!("serial:<the other end of {}>:{baud}", dev.display()),
            command_url: String::new(),
        })
    }

    fn pty(device_link: Option<&Path>, ap: &AutopilotConfig) -> Result<Self, CliError> {
        let pty = Pty::open().map_err(|e| CliError::context("cannot open a pseudo-terminal", e))?;
        let baud = baud(ap);
        let path = match device_link {
            Some(link) => {
                point_device_link(link, pty.path()).map_err(|e| {
                    CliError::context(format!("--device-link {}", link.display()), e)
                })?;
                link.to_path_buf()
            }
            None => pty.path().to_path_buf(),
        };
        Ok(Self {
            port: Port::Pty(pty),
            url: format!("serial:{}:{baud}", path.display()),
            command_url: String::new(),
        })
    }

    fn udp(ap: &AutopilotConfig) -> Result<Self, CliError> {
        let socket = std::net::UdpSocket::bind(&ap.udp_bind)
            .map_err(|e| CliError::context(format!("autopilot.udp_bind {}", ap.udp_bind), e))?;
        socket.set_nonblocking(true).map_err(CliError::runtime)?;
        let remote = ap
            .udp_remote
            .parse()
            .map_err(|_| CliError::Usage("autopilot.udp_remote: not an address".into()))?;
        let bound = socket.local_addr().map_err(CliError::runtime)?;
        Ok(match ap.udp_peer {
            UdpPeer::Fixed => Self {
                port: Port::Udp {
                    socket,
                    remote: Some(remote),
                    policy: UdpPeer::Fixed,
                    peer_changes: 0,
                },
                url: format!("udpin:{}", ap.udp_remote),
                command_url: format!("udpout:{bound}"),
            },
            // The sim learns its peer: the companion uses one shared
            // address (udp_remote) for every process.
            policy => Self {
                port: Port::Udp {
                    socket,
                    remote: None,
                    policy,
                    peer_changes: 0,
                },
                url: format!("udp:{}:{bound}", ap.udp_remote),
                command_url: String::new(),
            },
        })
    }
}

/// Points the symlink `link` at `target` atomically (a new symlink renamed over it).
pub(super) fn point_device_link(link: &Path, target: &Path) -> std::io::Result<()> {
    let tmp = link.with_extension("new-link");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}
