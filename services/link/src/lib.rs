//! The MAVLink link to the autopilot: connection URLs, the serial /
//! pseudo-terminal and UDP transports, framing ([`frame`]), message
//! builders ([`messages`]) and the simulated UART ([`pacing`]).
//!
//! One `send` is one `write()` (one frame or one datagram), so two processes
//! writing to the same tty (ingest's heartbeats, actuator's motor commands)
//! never interleave the bytes of their frames: the tty layer serialises
//! whole writes.

pub mod frame;
pub mod messages;
pub mod pacing;
pub mod pty;
pub mod signing;

use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::os::fd::{AsRawFd, RawFd};
use std::path::PathBuf;
use std::time::Duration;

/// Where the autopilot is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkUrl {
    /// `serial:<device>:<baud>`: a UART, USB CDC device or pseudo-terminal.
    Serial { device: PathBuf, baud: u32 },
    /// `udpin:<ip>:<port>` (or `udpin:<port>`, on loopback): bind and reply
    /// to the first peer that sends to us (locked to it: the socket is
    /// connected, the kernel drops anyone else's datagrams).
    UdpIn { bind: SocketAddr },
    /// `udpout:<ip>:<port>`: a socket connected to that address (only its
    /// datagrams are received).
    UdpOut { remote: SocketAddr },
    /// `udp:<bind ip>:<port>:<remote ip>:<port>`: fixed both ends. The
    /// local port is shared (SO_REUSEADDR + SO_REUSEPORT) by every process
    /// of the companion: ingest (and the preflight) receive on it, connected
    /// to the autopilot, the actuator sends from it ([`Link::open_sender`]),
    /// so the autopilot hears one address whatever its peer policy.
    Udp {
        bind: SocketAddr,
        remote: SocketAddr,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("link URL {url:?}: {why} (expected serial:<device>:<baud>, udpin:<ip>:<port>, udpout:<ip>:<port> or udp:<ip>:<port>:<ip>:<port>)")]
    BadUrl { url: String, why: String },
    #[error("cannot open {what}: {source}")]
    Open { what: String, source: io::Error },
    #[error("link {what}: {source}")]
    Io { what: String, source: io::Error },
}

fn resolve(url: &str, s: &str) -> Result<SocketAddr, LinkError> {
    s.to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| LinkError::BadUrl {
            url: url.into(),
            why: format!("{s:?} is not an ip:port address"),
        })
}

impl std::str::FromStr for LinkUrl {
    type Err = LinkError;
    fn from_str(url: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| LinkError::BadUrl {
            url: url.into(),
            why: why.into(),
        };
        let (scheme, rest) = url.split_once(':').ok_or_else(|| bad("no scheme"))?;
        match scheme {
            "serial" => {
                let (device, baud) = rest.rsplit_once(':').ok_or_else(|| bad("no baud rate"))?;
                let baud: u32 = baud
                    .parse()
                    .ok()
                    .filter(|b| (1200..=12_000_000).contains(b))
                    .ok_or_else(|| bad("the baud rate must be a number 1200–12000000"))?;
                if device.is_empty() {
                    return Err(bad("no device path"));
                }
                Ok(LinkUrl::Serial {
                    device: device.into(),
                    baud,
                })
            }
            "udpin" => Ok(LinkUrl::UdpIn {
                bind: match rest.parse::<u16>() {
                    // a bare port: loopback, not every interface
                    Ok(port) => SocketAddr::from(([127, 0, 0, 1], port)),
                    Err(_) => resolve(url, rest)?,
                },
            }),
            "udpout" => Ok(LinkUrl::UdpOut {
                remote: resolve(url, rest)?,
            }),
            "udp" => {
                let parts: Vec<&str> = rest.split(':').collect();
                if parts.len() != 4 {
                    return Err(bad("udp: needs <bind ip>:<port>:<remote ip>:<port>"));
                }
                Ok(LinkUrl::Udp {
                    bind: resolve(url, &format!("{}:{}", parts[0], parts[1]))?,
                    remote: resolve(url, &format!("{}:{}", parts[2], parts[3]))?,
                })
            }
            other => Err(bad(&format!("unknown scheme {other:?}"))),
        }
    }
}

impl std::fmt::Display for LinkUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkUrl::Serial { device, baud } => write!(f, "serial:{}:{baud}", device.display()),
            LinkUrl::UdpIn { bind } => write!(f, "udpin:{bind}"),
            LinkUrl::UdpOut { remote } => write!(f, "udpout:{remote}"),
            LinkUrl::Udp { bind, remote } => write!(f, "udp:{bind}:{remote}"),
        }
    }
}

/// An open connection. Reads and writes never block longer than asked.
pub struct Link {
    transport: Transport,
    url: LinkUrl,
    follow_any: bool,
}

enum Transport {
    Tty(serialport::TTYPort),
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
        learn_peer: bool,
        /// connect()ed to `peer`: the kernel filters what we receive.
        connected: bool,
    },
}

impl Link {
    pub fn open(url: &LinkUrl) -> Result<Link, LinkError> {
        let transport = match url {
            LinkUrl::Serial { device, baud } => {
                // Ingest and actuator share the device: a shared lock, no TIOCEXCL.
                let port = serialport::new(device.to_string_lossy(), *baud)
                    .timeout(Duration::from_millis(100))
                    .exclusive(false)
                    .open_native()
                    .map_err(|e| LinkError::Open {
                        what: device.display().to_string(),
                        source: io::Error::other(e.to_string()),
                    })?;
                set_nonblocking(port.as_raw_fd()).map_err(|source| LinkError::Open {
                    what: device.display().to_string(),
                    source,
                })?;
                Transport::Tty(port)
            }
            LinkUrl::UdpIn { bind } => Transport::Udp {
                socket: udp(bind)?,
                peer: None,
                learn_peer: true,
                connected: false,
            },
            LinkUrl::UdpOut { remote } => {
                let any: SocketAddr = if remote.is_ipv4() {
                    "0.0.0.0:0".parse().expect("literal")
                } else {
                    "[::]:0".parse().expect("literal")
                };
                let socket = udp(&any)?;
                socket.connect(remote).map_err(|source| LinkError::Open {
                    what: format!("udpout {remote}"),
                    source,
                })?;
                Transport::Udp {
                    socket,
                    peer: Some(*remote),
                    learn_peer: false,
                    connected: true,
                }
            }
            LinkUrl::Udp { bind, remote } => Transport::Udp {
                socket: udp_shared(bind, Some(remote))?,
                peer: Some(*remote),
                learn_peer: false,
                connected: false,
            },
        };
        Ok(Link {
            transport,
            url: url.clone(),
            follow_any: false,
        })
    }

    /// Like [`open`](Self::open), for a process that only sends (the
    /// actuator): a `udp:` link binds the shared local port unconnected, so
    /// the kernel keeps delivering the autopilot's datagrams to the
    /// connected receiver (ingest) — a connected socket outranks the
    /// unconnected ones of its SO_REUSEPORT group.
    pub fn open_sender(url: &LinkUrl) -> Result<Link, LinkError> {
        match url {
            LinkUrl::Udp { bind, remote } => Ok(Link {
                transport: Transport::Udp {
                    socket: udp_shared(bind, None)?,
                    peer: Some(*remote),
                    learn_peer: false,
                    // bound to the shared port, not connected: it only sends
                    connected: false,
                },
                url: url.clone(),
                follow_any: false,
            }),
            _ => Self::open(url),
        }
    }

    pub fn url(&self) -> &LinkUrl {
        &self.url
    }

    /// A `udpin` link that answers whoever sent the last datagram instead
    /// of locking to the first peer (anyone who can reach the port can then
    /// take the link over: only for a trusted network).
    pub fn follow_any_peer(&mut self) {
        if let (LinkUrl::UdpIn { .. }, Transport::Udp { learn_peer, .. }) =
            (&self.url, &mut self.transport)
        {
            *learn_peer = true;
            self.follow_any = true;
        }
    }

    /// The peer of a datagram link (`udpin`: the one it locked to).
    pub fn peer(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Tty(_) => None,
            Transport::Udp { peer, .. } => *peer,
        }
    }

    pub fn fd(&self) -> RawFd {
        match &self.transport {
            Transport::Tty(p) => p.as_raw_fd(),
            Transport::Udp { socket, .. } => socket.as_raw_fd(),
        }
    }

    /// [`Link::open`], then [`Link::discard_pending_input`]: a reader that
    /// starts on what arrives from now on; the bytes dropped.
    pub fn open_discarding(url: &LinkUrl) -> Result<(Link, usize), LinkError> {
        let mut link = Self::open(url)?;
        let what = url.to_string();
        let dropped = link
            .discard_pending_input()
            .map_err(|source| LinkError::Open { what, source })?;
        Ok((link, dropped))
    }

    /// Drops the bytes the kernel holds for this link, unread: a tty keeps
    /// receiving while nobody reads it (the actuator and the sim hold it
    /// open), so a restarted reader would otherwise take hundreds of ms of
    /// old IMU frames for new ones. A new socket holds nothing. Returns the
    /// bytes that were ready to read (the line buffer's; more queued behind
    /// it go too).
    pub fn discard_pending_input(&mut self) -> io::Result<usize> {
        match &mut self.transport {
            Transport::Tty(p) => {
                let pending = serialport::SerialPort::bytes_to_read(p).unwrap_or(0) as usize;
                serialport::SerialPort::clear(p, serialport::ClearBuffer::Input)
                    .map_err(|e| io::Error::other(e.to_string()))?;
                Ok(pending)
            }
            Transport::Udp { .. } => Ok(0),
        }
    }

    /// Whether a datagram peer is known (a `udpin` link learns it from the
    /// first packet and cannot send before).
    pub fn can_send(&self) -> bool {
        match &self.transport {
            Transport::Tty(_) => true,
            Transport::Udp { peer, .. } => peer.is_some(),
        }
    }

    /// Writes one frame with a single `write()`/`send_to()`. A full kernel
    /// buffer is `WouldBlock` (the frame is dropped, like a UART overrun).
    pub fn send(&mut self, frame: &[u8]) -> io::Result<()> {
        match &mut self.transport {
            Transport::Tty(p) => {
                let n = write_fd(p.as_raw_fd(), frame)?;
                if n != frame.len() {
                    return Err(io::Error::new(
                        io::ErrorKind::WriteZero,
                        "short write to tty",
                    ));
                }
                Ok(())
            }
            Transport::Udp {
                socket,
                peer,
                connected,
                ..
            } => match peer {
                Some(_) if *connected => socket.send(frame).map(|_| ()),
                Some(p) => socket.send_to(frame, *p).map(|_| ()),
                None => Err(io::Error::new(
                    io::ErrorKind::NotConnected,
                    "udpin link has not heard from its peer yet",
                )),
            },
        }
    }

    /// Reads what is available, waiting at most `timeout` for the first byte.
    /// Returns 0 on timeout.
    pub fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        match wait_readable(self.fd(), timeout) {
            Ok(true) => {}
            Ok(false) => return Ok(0),
            // A connected socket's pending ICMP error: the read below
            // collects (clears) it instead of polling on it again.
            Err(_) if matches!(self.transport, Transport::Udp { .. }) => {}
            Err(e) => return Err(e),
        }
        self.recv_now(buf)
    }

    /// Reads what is available without waiting (0 if nothing).
    pub fn recv_now(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match &mut self.transport {
            Transport::Tty(p) => match read_fd(p.as_raw_fd(), buf) {
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(0),
                r => r,
            },
            Transport::Udp {
                socket,
                peer,
                learn_peer,
                connected,
            } => match socket.recv_from(buf) {
                Ok((n, from)) => {
                    if *learn_peer {
                        *peer = Some(from);
                        if !self.follow_any {
                            // Locked to the first peer from now on.
                            *learn_peer = false;
                            *connected = socket.connect(from).is_ok();
                        }
                    }
                    Ok(n)
                }
                // the peer's port is closed (ICMP): nobody is listening yet
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::ConnectionRefused
                    ) =>
                {
                    Ok(0)
                }
                Err(e) => Err(e),
            },
        }
    }
}

fn udp(bind: &SocketAddr) -> Result<UdpSocket, LinkError> {
    let s = UdpSocket::bind(bind).map_err(|source| LinkError::Open {
        what: format!("udp {bind}"),
        source,
    })?;
    s.set_nonblocking(true).map_err(|source| LinkError::Open {
        what: format!("udp {bind}"),
        source,
    })?;
    Ok(s)
}

/// A non-blocking UDP socket on `bind` with SO_REUSEADDR and SO_REUSEPORT
/// (the companion's processes share it), connected to `connect` if given.
fn udp_shared(bind: &SocketAddr, connect: Option<&SocketAddr>) -> Result<UdpSocket, LinkError> {
    use std::os::fd::FromRawFd;
    let err = |source: io::Error| LinkError::Open {
        what: format!("udp {bind} (shared)"),
        source,
    };
    let domain = if bind.is_ipv4() {
        libc::AF_INET
    } else {
        libc::AF_INET6
    };
    // SAFETY: a new socket; the descriptor is owned by the UdpSocket below
    // (or closed on the error paths).
    let fd = unsafe { libc::socket(domain, libc::SOCK_DGRAM | libc::SOCK_CLOEXEC, 0) };
    if fd < 0 {
        return Err(err(io::Error::last_os_error()));
    }
    // SAFETY: `fd` is ours; from here the UdpSocket closes it.
    let socket = unsafe { UdpSocket::from_raw_fd(fd) };
    let one: libc::c_int = 1;
    for opt in [libc::SO_REUSEADDR, libc::SO_REUSEPORT] {
        // SAFETY: setsockopt with a c_int option value of the right size.
        let r = unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                opt,
                (&one as *const libc::c_int).cast(),
                core::mem::size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(err(io::Error::last_os_error()));
        }
    }
    let (storage, len) = sockaddr(bind);
    // SAFETY: `storage` holds a sockaddr of `len` bytes for this family.
    if unsafe { libc::bind(fd, (&storage as *const libc::sockaddr_storage).cast(), len) } < 0 {
        return Err(err(io::Error::last_os_error()));
    }
    if let Some(remote) = connect {
        socket.connect(remote).map_err(err)?;
    }
    socket.set_nonblocking(true).map_err(err)?;
    Ok(socket)
}

fn sockaddr(a: &SocketAddr) -> (libc::sockaddr_storage, libc::socklen_t) {
    // SAFETY: all-zero is a valid sockaddr_storage.
    let mut storage: libc::sockaddr_storage = unsafe { core::mem::zeroed() };
    let len = match a {
        SocketAddr::V4(v4) => {
            let sin = libc::sockaddr_in {
                sin_family: libc::AF_INET as libc::sa_family_t,
                sin_port: v4.port().to_be(),
                sin_addr: libc::in_addr {
                    s_addr: u32::from_ne_bytes(v4.ip().octets()),
                },
                sin_zero: [0; 8],
            };
            // SAFETY: sockaddr_storage is larger than sockaddr_in and aligned for it.
            unsafe { core::ptr::write((&mut storage as *mut libc::sockaddr_storage).cast(), sin) };
            core::mem::size_of::<libc::sockaddr_in>()
        }
        SocketAddr::V6(v6) => {
            let sin6 = libc::sockaddr_in6 {
                sin6_family: libc::AF_INET6 as libc::sa_family_t,
                sin6_port: v6.port().to_be(),
                sin6_flowinfo: v6.flowinfo(),
                sin6_addr: libc::in6_addr {
                    s6_addr: v6.ip().octets(),
                },
                sin6_scope_id: v6.scope_id(),
            };
            // SAFETY: sockaddr_storage is larger than sockaddr_in6 and aligned for it.
            unsafe { core::ptr::write((&mut storage as *mut libc::sockaddr_storage).cast(), sin6) };
            core::mem::size_of::<libc::sockaddr_in6>()
        }
    };
    (storage, len as libc::socklen_t)
}

pub(crate) fn set_nonblocking(fd: RawFd) -> io::Result<()> {
    // SAFETY: fcntl on a descriptor we own; no memory is passed.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags < 0 || libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) < 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

pub fn write_fd(fd: RawFd, bytes: &[u8]) -> io::Result<usize> {
    // SAFETY: the pointer and length describe `bytes`.
    let n = unsafe { libc::write(fd, bytes.as_ptr().cast(), bytes.len()) };
    if n < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(n as usize)
    }
}

pub fn read_fd(fd: RawFd, buf: &mut [u8]) -> io::Result<usize> {
    // SAFETY: the pointer and length describe `buf`.
    let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
    if n < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(n as usize)
    }
}

/// `ppoll` for readability with a nanosecond timeout (plain `poll` rounds to
/// milliseconds, too coarse for a 1 kHz loop). EINTR counts as "not ready".
pub fn wait_readable(fd: RawFd, timeout: Duration) -> io::Result<bool> {
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one pollfd, a valid timespec, no signal mask change.
    let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
    if r < 0 {
        let e = io::Error::last_os_error();
        if e.kind() == io::ErrorKind::Interrupted {
            return Ok(false);
        }
        return Err(e);
    }
    if r > 0 && pfd.revents & (libc::POLLERR | libc::POLLNVAL) != 0 {
        return Err(io::Error::new(
            io::ErrorKind::BrokenPipe,
            "descriptor error",
        ));
    }
    // POLLHUP with nothing to read: the other side is gone; report readable
    // so the read returns 0/EIO and the caller sees it.
    Ok(r > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_and_print() {
        let u: LinkUrl = "serial:/dev/ttyS2:921600".parse().unwrap();
        assert_eq!(
            u,
            LinkUrl::Serial {
                device: "/dev/ttyS2".into(),
                baud: 921600
            }
        );
        assert_eq!(u.to_string(), "serial:/dev/ttyS2:921600");
        let u: LinkUrl = "udpin:127.0.0.1:14540".parse().unwrap();
        assert!(matches!(u, LinkUrl::UdpIn { .. }));
        assert_eq!(
            "udpin:14550".parse::<LinkUrl>().unwrap().to_string(),
            "udpin:127.0.0.1:14550"
        );
        let u: LinkUrl = "udp:127.0.0.1:14560:127.0.0.1:14540".parse().unwrap();
        assert!(matches!(u, LinkUrl::Udp { .. }));
        for bad in [
            "",
            "serial:/dev/x",
            "serial:/dev/x:abc",
            "tcp:1.2.3.4:5",
            "udpin:nohost",
        ] {
            let e = bad.parse::<LinkUrl>().unwrap_err().to_string();
            assert!(e.contains("link URL"), "{bad}: {e}");
        }
    }

    #[test]
    fn processes_share_one_udp_address_and_the_receiver_gets_the_autopilots_datagrams() {
        use std::net::UdpSocket;
        let autopilot = UdpSocket::bind("127.0.0.1:0").unwrap();
        let ap = autopilot.local_addr().unwrap();
        // a free port for the companion
        let port = UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let url: LinkUrl = format!("udp:127.0.0.1:{port}:{ap}").parse().unwrap();
        let mut ingest = Link::open(&url).unwrap();
        let mut actuator = Link::open_sender(&url).unwrap();
        // a second receiver-less sender too (say, a restarted actuator)
        let _second = Link::open_sender(&url).unwrap();
        let mut buf = [0u8; 64];
        for k in 0..50u8 {
            actuator.send(&[k]).unwrap();
            ingest.send(&[100 + k]).unwrap();
            autopilot
                .set_read_timeout(Some(Duration::from_secs(1)))
                .unwrap();
            for _ in 0..2 {
                let (_, from) = autopilot.recv_from(&mut buf).unwrap();
                assert_eq!(from.port(), port, "one address for both processes");
            }
            autopilot
                .send_to(&[k], format!("127.0.0.1:{port}"))
                .unwrap();
            let n = ingest.recv(&mut buf, Duration::from_secs(1)).unwrap();
            assert_eq!(&buf[..n], &[k], "the receiver gets every datagram");
        }
        assert_eq!(
            actuator.recv(&mut buf, Duration::from_millis(10)).unwrap(),
            0
        );
    }

    #[test]
    fn udp_links_exchange_frames() {
        let mut a = Link::open(&"udpin:127.0.0.1:0".parse().unwrap()).unwrap();
        let port = match &a.transport {
            Transport::Udp { socket, .. } => socket.local_addr().unwrap().port(),
            _ => unreachable!(),
        };
        let mut b = Link::open(&format!("udpout:127.0.0.1:{port}").parse().unwrap()).unwrap();
        assert!(!a.can_send());
        b.send(b"hello").unwrap();
        let mut buf = [0u8; 64];
        let n = a.recv(&mut buf, Duration::from_secs(1)).unwrap();
        assert_eq!(&buf[..n], b"hello");
        assert!(a.can_send());
        a.send(b"back").unwrap();
        let n = b.recv(&mut buf, Duration::from_secs(1)).unwrap();
        assert_eq!(&buf[..n], b"back");
        assert_eq!(a.recv(&mut buf, Duration::from_millis(5)).unwrap(), 0);
    }

    fn port_of(l: &Link) -> u16 {
        match &l.transport {
            Transport::Udp { socket, .. } => socket.local_addr().unwrap().port(),
            _ => unreachable!(),
        }
    }

    #[test]
    fn udpin_locks_to_its_first_peer_and_udpout_hears_only_its_own() {
        let mut buf = [0u8; 64];
        for follow in [false, true] {
            let mut a = Link::open(&"udpin:0".parse().unwrap()).unwrap();
            if follow {
                a.follow_any_peer();
            }
            let to_a: LinkUrl = format!("udpout:127.0.0.1:{}", port_of(&a)).parse().unwrap();
            let (mut gcs, mut intruder) = (Link::open(&to_a).unwrap(), Link::open(&to_a).unwrap());
            gcs.send(b"gcs").unwrap();
            assert_eq!(a.recv(&mut buf, Duration::from_secs(1)).unwrap(), 3);
            intruder.send(b"intruder").unwrap();
            let n = a.recv(&mut buf, Duration::from_millis(200)).unwrap();
            if follow {
                assert_eq!(&buf[..n], b"intruder");
            } else {
                assert_eq!(n, 0, "a locked udpin heard a second peer");
                a.send(b"to gcs").unwrap();
                assert_eq!(gcs.recv(&mut buf, Duration::from_secs(1)).unwrap(), 6);
            }
        }
        // udpout: a stranger's datagram to our port is not received
        let far = Link::open(&"udpin:0".parse().unwrap()).unwrap();
        let mut out = Link::open(
            &format!("udpout:127.0.0.1:{}", port_of(&far))
                .parse()
                .unwrap(),
        )
        .unwrap();
        let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
        stranger
            .send_to(b"x", ("127.0.0.1", port_of(&out)))
            .unwrap();
        assert_eq!(out.recv(&mut buf, Duration::from_millis(200)).unwrap(), 0);
        // nobody listening: the ICMP error is no receive error
        drop(far);
        out.send(b"anyone?").unwrap();
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(out.recv(&mut buf, Duration::from_millis(50)).unwrap(), 0);
    }
}
