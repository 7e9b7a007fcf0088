//! Child processes of rhands that must not outlive it (`docs/ARCHITECTURE.md`, "Stages in
//! processes of their own").
//!
//! `rhands demo` runs its training stages and its benchmark as children. A child left running
//! after its parent was killed would keep a run folder locked and keep writing to it while the
//! user starts the demo again, so on Linux [`die_with_parent`] asks the kernel to send the child
//! SIGKILL when the parent ends, however it ends.

use std::process::Command;

/// Makes `cmd`'s process receive SIGKILL when this process ends (Linux; elsewhere a no-op). The
/// request is made in the child between `fork` and `exec`; a child whose parent already ended by
/// then exits at once instead of running orphaned.
pub fn die_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        let parent = std::process::id();
        // SAFETY: the closure runs in the forked child before `exec` and calls only `prctl` and
        // `getppid`, both async-signal-safe; it allocates nothing and touches no shared state.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent already ended: no such process to run for (an OS error allocates
                // nothing, unlike a custom one).
                if libc::getppid() as u32 != parent {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}
