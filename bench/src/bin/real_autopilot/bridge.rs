//! The serial line to ArduPilot SITL: its SERIAL2 TCP server bridged to a
//! pseudo-terminal that the stack opens as `serial:<pty>:921600`, as it
//! opens a Pixhawk's TELEM port. (../shared/ardupilot-sitl's README uses
//! socat for this; socat is not on every machine, and the project has its
//! own pty already: flight_link::pty.)

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::fd::RawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use flight_link::pty::Pty;

use crate::error::HarnessError;

pub struct SerialBridge {
    pub pty_path: PathBuf,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

/// Waits up to 100 ms for the pty master to be readable.
fn readable(fd: RawFd) -> bool {
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd for the duration of the call.
    unsafe { libc::poll(&mut p, 1, 100) > 0 }
}

impl SerialBridge {
    pub fn open(tcp: SocketAddr) -> Result<Self, HarnessError> {
        let err = |e: std::io::Error| {
            HarnessError::Harness(format!("serial line to the autopilot ({tcp}): {e}"))
        };
        let stream = TcpStream::connect_timeout(&tcp, Duration::from_secs(5)).map_err(err)?;
        stream.set_nodelay(true).map_err(err)?;
        stream
            .set_read_timeout(Some(Duration::from_millis(100)))
            .map_err(err)?;
        let pty = Arc::new(Pty::open().map_err(err)?);
        let stop = Arc::new(AtomicBool::new(false));
        let pty_path = pty.path().to_path_buf();
        let (mut rx, mut tx) = (stream.try_clone().map_err(err)?, stream);
        let (p1, s1) = (pty.clone(), stop.clone());
        let to_pty = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while !s1.load(Ordering::Relaxed) {
                let n = match rx.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => n,
                    Err(_) => continue,
                };
                // A full pty (nobody reads yet: the stack not started)
                // drops the rest, as a UART's receiver would.
                let mut off = 0;
                while off < n {
                    match p1.write(&buf[off..n]) {
                        Ok(k) if k > 0 => off += k,
                        _ => break,
                    }
                }
            }
        });
        let (p2, s2) = (pty, stop.clone());
        let from_pty = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while !s2.load(Ordering::Relaxed) {
                if !readable(p2.master_fd()) {
                    continue;
                }
                match p2.read(&mut buf) {
                    Ok(0) => {}
                    Ok(n) => {
                        if tx.write_all(&buf[..n]).is_err() {
                            break;
                        }
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        });
        Ok(Self {
            pty_path,
            stop,
            threads: vec![to_pty, from_pty],
        })
    }
}

impl Drop for SerialBridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
