//! The process's own CPU time and memory from `/proc` (Linux), for the benchmarks and the soak.

/// User + system CPU time of this process (s); NaN where `/proc` cannot be read.
pub fn cpu_s() -> f64 {
    // utime + stime of this process, in clock ticks (100 Hz on Linux).
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1.split_whitespace().collect::<Vec<_>>();
            Some((rest.get(11)?.parse::<f64>().ok()? + rest.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

/// Peak resident memory so far (VmHWM, MB); None where `/proc` cannot be read.
pub fn peak_rss_mb() -> Option<f64> {
    status_mb("VmHWM:")
}

/// Resident memory now (VmRSS, MB), after handing freed heap back to the system (glibc keeps
/// freed small blocks otherwise, and what was freed would not show); None where `/proc` cannot
/// be read.
pub fn rss_mb() -> Option<f64> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free memory of glibc's own arenas; any pad is valid.
    unsafe {
        libc::malloc_trim(0);
    }
    status_mb("VmRSS:")
}

/// Live heap now (MB): bytes allocated and not yet freed, counted by the binary's global
/// allocator (`crate::GLOBAL`).
pub fn heap_mb() -> Option<f64> {
    let s = crate::GLOBAL.stats();
    let live = s.bytes_allocated.checked_sub(s.bytes_deallocated)?;
    Some(live as f64 / (1024.0 * 1024.0))
}

fn status_mb(field: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let l = s.lines().find(|l| l.starts_with(field))?;
    let kb = l.split_whitespace().nth(1)?.parse::<f64>().ok()?;
    Some(kb / 1024.0)
}
