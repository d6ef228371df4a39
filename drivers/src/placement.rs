//! Where and how a latency-critical thread is scheduled: under SCHED_FIFO at a priority, on
//! chosen CPUs. What a controller's own update loop is given (ros2_control's controller
//! manager takes `thread_priority` and `cpu_affinity`), so the thread that answers it can
//! sit beside it, on the same isolated core or ahead of the estimator.

/// The scheduling of one thread; the default leaves it as the process's other threads are.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ThreadPlacement {
    /// SCHED_FIFO at this priority (1–99); `None` keeps the normal scheduler.
    pub fifo_priority: Option<u8>,
    /// The CPUs the thread may run on; empty keeps the process's own set.
    pub cpus: Vec<usize>,
}

/// Why a placement could not be applied.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlacementError {
    #[error("run the thread under SCHED_FIFO at priority {priority}: {detail}")]
    Priority { priority: u8, detail: String },
    #[error("pin the thread to CPUs {cpus:?}: {detail}")]
    Cpus { cpus: Vec<usize>, detail: String },
}

impl ThreadPlacement {
    /// Applies the placement to the calling thread only (Linux schedules threads; 0 in the
    /// calls below is the caller). The CPUs first: a priority that fails then leaves a
    /// thread pinned but unstarted, which the caller ends anyway.
    pub fn apply(&self) -> Result<(), PlacementError> {
        if !self.cpus.is_empty() {
            pin(&self.cpus).map_err(|detail| PlacementError::Cpus { cpus: self.cpus.clone(), detail })?;
        }
        if let Some(priority) = self.fifo_priority {
            set_fifo(priority).map_err(|detail| PlacementError::Priority { priority, detail })?;
        }
        Ok(())
    }

    /// Whether this process may apply the placement: tried on a thread that ends at once,
    /// so a configuration check refuses what starting the real thread would.
    pub fn check(&self) -> Result<(), PlacementError> {
        let probe = self.clone();
        let thread = std::thread::Builder::new().name("placement-probe".into()).spawn(move || probe.apply());
        let failed = |detail: String| match self.fifo_priority {
            Some(priority) => PlacementError::Priority { priority, detail },
            None => PlacementError::Cpus { cpus: self.cpus.clone(), detail },
        };
        thread
            .map_err(|e| failed(format!("start a probe thread: {e}")))?
            .join()
            .unwrap_or_else(|_| Err(failed("the probe thread panicked".into())))
    }
}

fn set_fifo(priority: u8) -> Result<(), String> {
    let param = libc::sched_param { sched_priority: i32::from(priority) };
    // SAFETY: `param` is a valid sched_param that outlives the call.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        return Ok(());
    }
    let e = std::io::Error::last_os_error();
    let hint = if e.raw_os_error() == Some(libc::EPERM) {
        " (the process may not use real-time scheduling: it needs RLIMIT_RTPRIO of at least the \
         priority or CAP_SYS_NICE, and no seccomp filter against it)"
    } else {
        ""
    };
    Err(format!("{e}{hint}"))
}

/// Pins the calling thread to `cpus`, each of which must be in the process's own set (a
/// CPU outside it, or one the machine lacks, is named rather than silently dropped, as
/// `sched_setaffinity` would drop it if any other CPU in the set were allowed).
fn pin(cpus: &[usize]) -> Result<(), String> {
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: cpu_set_t is plain data; all zeroes is the empty set.
    let mut allowed: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `allowed` is a cpu_set_t of `size` bytes.
    if unsafe { libc::sched_getaffinity(0, size, &mut allowed) } != 0 {
        return Err(format!("read the allowed CPUs: {}", std::io::Error::last_os_error()));
    }
    let max = 8 * size;
    // SAFETY (the CPU_* calls): every index is below the set's capacity `max`.
    let in_allowed = |c: usize| c < max && unsafe { libc::CPU_ISSET(c, &allowed) };
    if let Some(&c) = cpus.iter().find(|&&c| !in_allowed(c)) {
        let list: Vec<String> = (0..max).filter(|&c| in_allowed(c)).map(|c| c.to_string()).collect();
        return Err(format!("CPU {c} is not one this process may run on (allowed: {})", list.join(",")));
    }
    // SAFETY: as above.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cpus {
        // SAFETY: `c` is below `max`, checked above.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    // SAFETY: `set` is a cpu_set_t of `size` bytes.
    if unsafe { libc::sched_setaffinity(0, size, &set) } != 0 {
        return Err(std::io::Error::last_os_error().to_string());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_the_process_may_not_use_is_named_and_nothing_changes() {
        let p = ThreadPlacement { fifo_priority: None, cpus: vec![0, 5000] };
        let e = p.check().unwrap_err();
        assert!(
            matches!(&e, PlacementError::Cpus { cpus, detail }
                if cpus == &[0, 5000] && detail.starts_with("CPU 5000 is not one this process may run on (allowed: 0")),
            "{e}"
        );
    }

    #[test]
    fn an_allowed_cpu_pins_only_the_thread_that_asked() {
        let before = std::fs::read_to_string("/proc/thread-self/status").unwrap();
        let cpus_allowed =
            |status: &str| status.lines().find(|l| l.starts_with("Cpus_allowed_list:")).unwrap().to_owned();
        let pinned = std::thread::spawn(|| {
            ThreadPlacement { fifo_priority: None, cpus: vec![0] }.apply().unwrap();
            std::fs::read_to_string("/proc/thread-self/status").unwrap()
        })
        .join()
        .unwrap();
        assert_eq!(cpus_allowed(&pinned), "Cpus_allowed_list:\t0");
        let after = std::fs::read_to_string("/proc/thread-self/status").unwrap();
        assert_eq!(cpus_allowed(&after), cpus_allowed(&before));
    }
}
