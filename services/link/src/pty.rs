//! Pseudo-terminals: the simulated Pixhawk's stand-in for a UART. The sim
//! holds the master side; the pipeline opens the slave path exactly like a
//! real serial device, so the same code path is exercised.

use std::ffi::CStr;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::{Path, PathBuf};

/// A pty pair. Dropping it closes both sides.
pub struct Pty {
    master: OwnedFd,
    /// Kept open so the pty survives pipeline restarts (a pty whose last
    /// slave closes reports EIO on the master).
    _slave: OwnedFd,
    path: PathBuf,
}

impl Pty {
    /// Opens a new pair in raw mode (no echo, no line editing, 8N1).
    pub fn open() -> io::Result<Pty> {
        // SAFETY: plain libc calls; every returned descriptor is checked and
        // wrapped in an OwnedFd at once.
        unsafe {
            let m = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY);
            if m < 0 {
                return Err(io::Error::last_os_error());
            }
            let master = OwnedFd::from_raw_fd(m);
            if libc::grantpt(m) != 0 || libc::unlockpt(m) != 0 {
                return Err(io::Error::last_os_error());
            }
            let mut name = [0 as libc::c_char; 128];
            if libc::ptsname_r(m, name.as_mut_ptr(), name.len()) != 0 {
                return Err(io::Error::last_os_error());
            }
            let path = PathBuf::from(CStr::from_ptr(name.as_ptr()).to_string_lossy().into_owned());
            let cpath = std::ffi::CString::new(path.as_os_str().as_encoded_bytes())
                .map_err(|_| io::Error::other("pty path with NUL"))?;
            let s = libc::open(cpath.as_ptr(), libc::O_RDWR | libc::O_NOCTTY);
            if s < 0 {
                return Err(io::Error::last_os_error());
            }
            let slave = OwnedFd::from_raw_fd(s);
            let mut tio: libc::termios = core::mem::zeroed();
            if libc::tcgetattr(s, &mut tio) != 0 {
                return Err(io::Error::last_os_error());
            }
            libc::cfmakeraw(&mut tio);
            if libc::tcsetattr(s, libc::TCSANOW, &tio) != 0 {
                return Err(io::Error::last_os_error());
            }
            super::set_nonblocking(m)?;
            Ok(Pty {
                master,
                _slave: slave,
                path,
            })
        }
    }

    /// The slave device path (`/dev/pts/N`), what a user passes as `serial:<path>:<baud>`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn master_fd(&self) -> RawFd {
        self.master.as_raw_fd()
    }

    /// One `write()` on the master; `WouldBlock` when the slave's buffer is full.
    pub fn write(&self, frame: &[u8]) -> io::Result<usize> {
        super::write_fd(self.master.as_raw_fd(), frame)
    }

    /// Whatever the master has to read (0 when nothing).
    pub fn read(&self, buf: &mut [u8]) -> io::Result<usize> {
        match super::read_fd(self.master.as_raw_fd(), buf) {
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(0),
            r => r,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Link, LinkUrl};
    use std::time::Duration;

    #[test]
    fn bytes_cross_the_pty_both_ways_through_a_serial_link() {
        let pty = Pty::open().unwrap();
        let url = LinkUrl::Serial {
            device: pty.path().to_path_buf(),
            baud: 921_600,
        };
        let mut link = Link::open(&url).unwrap();
        assert_eq!(pty.write(b"\xfd\x01\x02").unwrap(), 3);
        let mut buf = [0u8; 16];
        let n = link.recv(&mut buf, Duration::from_secs(1)).unwrap();
        assert_eq!(&buf[..n], b"\xfd\x01\x02");
        link.send(b"cmd").unwrap();
        std::thread::sleep(Duration::from_millis(10));
        let n = pty.read(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"cmd");
    }

    #[test]
    fn a_reopened_serial_link_discards_what_came_while_nobody_read() {
        let pty = Pty::open().unwrap();
        let url = LinkUrl::Serial {
            device: pty.path().to_path_buf(),
            baud: 921_600,
        };
        // Written while no reader is attached: the pty keeps it, more than
        // its 4 KB line buffer.
        let mut written = 0;
        for _ in 0..16 {
            written += pty.write(&[0x55; 1024]).unwrap_or(0);
        }
        assert!(written > 8192, "{written}");
        std::thread::sleep(Duration::from_millis(20));
        let (mut link, dropped) = Link::open_discarding(&url).unwrap();
        assert!(dropped > 0);
        let mut buf = [0u8; 16];
        assert_eq!(link.recv(&mut buf, Duration::from_millis(50)).unwrap(), 0);
        pty.write(b"new").unwrap();
        let n = link.recv(&mut buf, Duration::from_secs(1)).unwrap();
        assert_eq!(&buf[..n], b"new");
    }
}
