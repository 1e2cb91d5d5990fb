//! Which CPU the calling thread is running on, read from `/proc/thread-self/stat` (safe, no
//! FFI), so a report can say when the two peers of a latency test shared one CPU: on a loaded
//! 2-core machine that happens, and such messages wait for a context switch.

/// The CPU the calling thread last ran on (i.e. now), `None` when `/proc` is unreadable.
pub fn current_cpu() -> Option<u16> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    parse_processor(&stat)
}

/// Field 39 (`processor`) of a `stat` line. The command name (field 2) may hold spaces and
/// parentheses, so fields are counted after its last `)`.
fn parse_processor(stat: &str) -> Option<u16> {
    let (_, rest) = stat.rsplit_once(')')?;
    rest.split_whitespace().nth(39 - 3)?.parse().ok()
}

/// Pins the calling thread (and the threads it starts later) to one CPU, so sender and
/// receiver never share a core on a 2-core machine. Returns false when the kernel refused.
pub fn pin_to_cpu(cpu: usize) -> bool {
    // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET only write into it, and
    // sched_setaffinity(0, ...) reads it for the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn parses_field_39() {
        let fields: Vec<String> =
            (3..=52).map(|i| if i == 39 { "1".into() } else { (i * 10).to_string() }).collect();
        let line = format!("1234 (vigil (x) y) {}", fields.join(" "));
        assert_eq!(parse_processor(&line), Some(1));
        assert_eq!(parse_processor("garbage"), None);
        let cpus = std::thread::available_parallelism().unwrap().get();
        assert!(usize::from(current_cpu().unwrap()) < cpus.max(1024));
    }
}
