//! A futex doorbell in shared memory: the cheaper wake-up of
//! `pipeline.wake = "futex"`.
//!
//! iceoryx2 0.10's event (a UNIX datagram socket per listener) costs about
//! nine syscalls per hop here (measured with `strace -c` on the estimator:
//! recvfrom ×2, fcntl ×4, setsockopt, and a sendto per listener); a futex
//! costs one `FUTEX_WAKE` on the publisher's side (skipped when nobody
//! waits) and one `FUTEX_WAIT` on the subscriber's. No crate offers a
//! cross-process futex on a named shared page, so it is written here: a
//! 64-byte file in /dev/shm holding a sequence counter and a waiter count.
//!
//! Correctness is the classic futex pattern: a subscriber reads the
//! sequence, checks its queue, and sleeps only while the sequence still has
//! the value it read; a publisher sends the sample first, then bumps the
//! sequence, then wakes if anyone waits. A sample published between the
//! check and the sleep changes the sequence, so the sleep returns at once.

use std::fs::OpenOptions;
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

const BELL_BYTES: usize = 64;

#[repr(C)]
struct Shared {
    seq: AtomicU32,
    waiters: AtomicU32,
}

/// One topic's doorbell (both ends open the same file).
pub struct Doorbell {
    ptr: *mut Shared,
    path: PathBuf,
}

// SAFETY: the mapping is shared memory accessed only through atomics.
unsafe impl Send for Doorbell {}

/// Where the doorbells of an instance live.
pub fn bell_path(service: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/quad_bell_{}", service.replace('/', "_")))
}

/// Removes the doorbells of `instance` (when its flight is over).
pub fn remove_bells(instance: &str) {
    let prefix = format!("quad_bell_{instance}_");
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Removes the doorbells of an instance when it drops: for whoever made the
/// instance and leaves before its stages can (a test, a fault trial).
/// Declared before the publishers, subscribers and child processes it
/// outlives.
pub struct BellsGuard(String);

impl BellsGuard {
    pub fn new(instance: &str) -> BellsGuard {
        BellsGuard(instance.to_string())
    }
}

impl Drop for BellsGuard {
    fn drop(&mut self) {
        remove_bells(&self.0);
    }
}

/// Opens (or creates) `path` as a private shared-memory file of at least
/// `len` bytes and maps it read-write (`MAP_SHARED`). Mode 0600 and no
/// symbolic link, owner checked: another user must neither ring, silence nor
/// redirect it (/dev/shm is world-writable). A new file is zero-filled.
pub fn map_private_shm(path: &std::path::Path, len: usize) -> std::io::Result<*mut libc::c_void> {
    use std::os::unix::fs::{MetadataExt as _, OpenOptionsExt as _};
    let f = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)?;
    let meta = f.metadata()?;
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    if meta.uid() != euid || !meta.file_type().is_file() || meta.mode() & 0o077 != 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::PermissionDenied,
            format!(
                "{}: owned by uid {} with mode {:o}, not a private file of uid {euid}: refused",
                path.display(),
                meta.uid(),
                meta.mode() & 0o7777
            ),
        ));
    }
    if meta.len() < len as u64 {
        f.set_len(len as u64)?;
    }
    // SAFETY: a shared read-write mapping of a file of at least `len` bytes;
    // the fd may be closed after mmap.
    let p = unsafe {
        libc::mmap(
            core::ptr::null_mut(),
            len,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            f.as_raw_fd(),
            0,
        )
    };
    if p == libc::MAP_FAILED {
        return Err(std::io::Error::last_os_error());
    }
    Ok(p)
}

impl Doorbell {
    /// Opens (or creates) the doorbell of `service` (`<instance>/<topic>`).
    pub fn open(service: &str) -> std::io::Result<Doorbell> {
        let path = bell_path(service);
        // Zero-filled when new: seq 0, no waiters.
        let p = map_private_shm(&path, BELL_BYTES)?;
        Ok(Doorbell {
            ptr: p.cast(),
            path,
        })
    }

    fn shared(&self) -> &Shared {
        // SAFETY: the mapping lives as long as self and is at least 8 bytes.
        unsafe { &*self.ptr }
    }

    /// The current sequence (read before checking the queue).
    #[inline]
    pub fn seq(&self) -> u32 {
        self.shared().seq.load(Ordering::Acquire)
    }

    /// Publisher side, after the sample is sent.
    #[inline]
    pub fn ring(&self) {
        let s = self.shared();
        s.seq.fetch_add(1, Ordering::AcqRel);
        if s.waiters.load(Ordering::Acquire) > 0 {
            // SAFETY: futex on a 4-byte aligned word of shared memory.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    &s.seq as *const AtomicU32,
                    libc::FUTEX_WAKE,
                    i32::MAX,
                    core::ptr::null::<libc::timespec>(),
                );
            }
        }
    }

    /// Subscriber side: sleeps while the sequence is still `seen`, at most
    /// `timeout`. Returns early on a ring, a signal or a spurious wake.
    pub fn wait(&self, seen: u32, timeout: Duration) {
        let s = self.shared();
        let ts = libc::timespec {
            tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        s.waiters.fetch_add(1, Ordering::AcqRel);
        if s.seq.load(Ordering::Acquire) == seen {
            // SAFETY: as in `ring`; the timeout is relative (FUTEX_WAIT).
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    &s.seq as *const AtomicU32,
                    libc::FUTEX_WAIT,
                    seen,
                    &ts as *const libc::timespec,
                );
            }
        }
        s.waiters.fetch_sub(1, Ordering::AcqRel);
    }

    pub fn path(&self) -> &std::path::Path {
        &self.path
    }
}

impl Drop for Doorbell {
    fn drop(&mut self) {
        // SAFETY: unmapping what `open` mapped.
        unsafe { libc::munmap(self.ptr.cast(), BELL_BYTES) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_ring_wakes_a_waiter_and_a_missed_ring_is_not_lost() {
        let name = format!("test-{}/bell", std::process::id());
        let a = Doorbell::open(&name).unwrap();
        let b = Doorbell::open(&name).unwrap();
        // rung before the wait: the sequence moved, the wait returns at once
        let seen = b.seq();
        a.ring();
        let t = Instant::now();
        b.wait(seen, Duration::from_secs(2));
        assert!(t.elapsed() < Duration::from_millis(500));
        // rung during the wait, from another thread
        let seen = b.seq();
        let h = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            a.ring();
        });
        let t = Instant::now();
        b.wait(seen, Duration::from_secs(5));
        assert!(t.elapsed() < Duration::from_secs(2), "{:?}", t.elapsed());
        h.join().unwrap();
        // nobody rings: the timeout ends the wait
        let t = Instant::now();
        b.wait(b.seq(), Duration::from_millis(30));
        assert!(t.elapsed() >= Duration::from_millis(25));
        let _ = std::fs::remove_file(b.path());
    }

    #[test]
    fn a_finished_instance_s_bells_are_removed_and_no_other() {
        let (mine, other) = (
            format!("test-{}-rm", std::process::id()),
            format!("test-{}-rm2", std::process::id()),
        );
        let a = Doorbell::open(&format!("{mine}/imu")).unwrap();
        let b = Doorbell::open(&format!("{other}/imu")).unwrap();
        remove_bells(&mine);
        assert!(!a.path().exists());
        assert!(b.path().exists());
        remove_bells(&other);
        assert!(!b.path().exists());
    }

    #[test]
    fn the_bell_is_private_and_never_opened_through_a_link() {
        use std::os::unix::fs::PermissionsExt as _;
        let name = format!("test-{}/private", std::process::id());
        let bell = Doorbell::open(&name).unwrap();
        let mode = std::fs::metadata(bell.path()).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        // a world-readable bell (left by someone else's umask) is refused
        std::fs::set_permissions(bell.path(), std::fs::Permissions::from_mode(0o666)).unwrap();
        let e = Doorbell::open(&name).err().expect("refused").to_string();
        assert!(e.contains("mode 666"), "{e}");
        let _ = std::fs::remove_file(bell.path());
        // a symbolic link planted where the bell goes
        let target = std::env::temp_dir().join(format!("bell-target-{}", std::process::id()));
        std::fs::write(&target, [0u8; 64]).unwrap();
        let link_name = format!("test-{}/link", std::process::id());
        std::os::unix::fs::symlink(&target, bell_path(&link_name)).unwrap();
        assert!(Doorbell::open(&link_name).is_err(), "O_NOFOLLOW");
        let _ = std::fs::remove_file(bell_path(&link_name));
        let _ = std::fs::remove_file(target);
    }
}
