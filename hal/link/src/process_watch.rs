//! Noticing at once that a peer process has died (SIGKILL included), instead of when
//! its deadline passes: a pidfd (Linux 5.3+) becomes readable when the process exits,
//! and a zero-timeout poll of it costs one syscall.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};

pub struct ProcessWatch {
    pub pid: u32,
    fd: OwnedFd,
}

impl ProcessWatch {
    /// Watch process `pid`; an error if it does not exist (or pidfds are unavailable).
    pub fn open(pid: u32) -> std::io::Result<Self> {
        // SAFETY: pidfd_open takes a pid and flags and returns a new descriptor or -1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: a fresh descriptor this process owns.
        Ok(Self { pid, fd: unsafe { OwnedFd::from_raw_fd(fd as i32) } })
    }

    /// Whether the process has exited.
    pub fn exited(&self) -> bool {
        let mut p = libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        // SAFETY: one pollfd, zero timeout.
        let n = unsafe { libc::poll(&mut p, 1, 0) };
        n > 0 && p.revents & libc::POLLIN != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_killed_child_is_seen_exited_at_once() {
        let mut child = std::process::Command::new("sleep").arg("30").spawn().unwrap();
        let w = ProcessWatch::open(child.id()).unwrap();
        assert!(!w.exited());
        child.kill().unwrap();
        let t = std::time::Instant::now();
        while !w.exited() {
            assert!(t.elapsed() < std::time::Duration::from_secs(1));
        }
        let _ = child.wait();
        assert!(ProcessWatch::open(u32::MAX / 2).is_err(), "no such process");
    }
}
