//! Real time as libfranka sets it up for a control loop: the highest SCHED_FIFO
//! priority, memory locked (no page fault mid-tick), and optionally a pinned core.
//! `Enforce` makes any failure an error; `Ignore` reports it and goes on.

use crate::error::FciError;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RealtimePolicy {
    Enforce,
    #[default]
    Ignore,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct RealtimeConfig {
    pub policy: RealtimePolicy,
    /// Pin the calling thread to this core.
    pub cpu: Option<usize>,
}

/// Apply to the calling thread; the warnings of what did not take (policy `Ignore`).
pub fn enter(c: &RealtimeConfig) -> Result<Vec<String>, FciError> {
    let mut failed = Vec::new();
    // SAFETY: plain syscalls on this process/thread with valid arguments.
    unsafe {
        if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
            failed.push(format!("mlockall: {}", std::io::Error::last_os_error()));
        }
        let p = libc::sched_param { sched_priority: libc::sched_get_priority_max(libc::SCHED_FIFO) };
        if libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &p) != 0 {
            failed.push(format!("SCHED_FIFO priority {}: not permitted", p.sched_priority));
        }
        if let Some(cpu) = c.cpu {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                failed.push(format!("pin to core {cpu}: {}", std::io::Error::last_os_error()));
            }
        }
    }
    if c.policy == RealtimePolicy::Enforce && !failed.is_empty() {
        return Err(FciError::Realtime(format!(
            "{} (realtime = \"enforce\"; run with CAP_SYS_NICE and a memlock limit, or set \"ignore\")",
            failed.join("; ")
        )));
    }
    Ok(failed)
}
