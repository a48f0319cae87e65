//! Statistics of this process that the solve records and the tools report: peak resident
//! memory (with a per-phase reset where Linux allows it) and the machine's load.

/// Peak resident set size of this process, bytes (Linux `VmHWM`; 0 elsewhere).
pub fn peak_rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Resets this process's peak resident set size to its current size (Linux >= 4.0), so the
/// next [`peak_rss_bytes`] is the peak since now. `false` where that is refused.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The 1-minute load average (Linux), `None` where unknown.
pub fn load_average_1m() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
}

/// Lowers the calling thread's scheduling priority to nice 10 (Linux keeps a nice value per
/// thread). Background jobs run on such threads so that renders, at normal priority, get
/// the cores first; a no-op where it is not supported.
pub fn lower_thread_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority(2) on the calling thread (who = 0) touches no memory of ours.
    unsafe {
        let _ = libc::setpriority(libc::PRIO_PROCESS, 0, 10);
    }
}
