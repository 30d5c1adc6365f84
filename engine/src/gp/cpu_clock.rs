//! Test-only: this thread's CPU time, so that timings printed on a shared machine measure our
//! work rather than other processes' (wall time is printed beside it).

/// Seconds this thread has run on a CPU (`clock_gettime(CLOCK_THREAD_CPUTIME_ID)`, which
/// glibc provides and std already links), or `None` off 64-bit Linux.
pub(crate) fn thread_cpu_seconds() -> Option<f64> {
    #[cfg(all(target_os = "linux", target_pointer_width = "64"))]
    {
        #[repr(C)]
        struct Timespec {
            seconds: i64,
            nanoseconds: i64,
        }
        extern "C" {
            fn clock_gettime(clock: i32, time: *mut Timespec) -> i32;
        }
        const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
        let mut time = Timespec { seconds: 0, nanoseconds: 0 };
        // SAFETY: `time` is a valid, writable `struct timespec` (two 64-bit fields on 64-bit
        // Linux) and clock 3 is CLOCK_THREAD_CPUTIME_ID; the call writes nothing else.
        let status = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut time) };
        if status == 0 {
            return Some(time.seconds as f64 + time.nanoseconds as f64 * 1e-9);
        }
    }
    None
}

/// Runs `f` `runs` times and returns the least CPU time (wall time where CPU time is
/// unavailable) of one run, with the last result.
pub(crate) fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..runs {
        let started_cpu = thread_cpu_seconds();
        let started = std::time::Instant::now();
        last = Some(f());
        let wall = started.elapsed().as_secs_f64();
        let elapsed = match (started_cpu, thread_cpu_seconds()) {
            (Some(a), Some(b)) => b - a,
            _ => wall,
        };
        best = best.min(elapsed);
    }
    (best, last.expect("at least one run"))
}
