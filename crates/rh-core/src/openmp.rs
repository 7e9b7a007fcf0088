//! How long libtorch's OpenMP workers spin before they sleep (`docs/ARCHITECTURE.md`, "Two
//! thread pools").
//!
//! libtorch runs its parallel operators on libgomp's thread team; rhands runs its own CPU stages
//! (visibility, render plans, primitive placement, posing) on rayon's pool, and a frame or a
//! training step alternates between the two. After each parallel operator libgomp's idle workers
//! busy-wait for `GOMP_SPINCOUNT` iterations (300,000 by default, a few milliseconds) before they
//! sleep, so on a 2-core machine every rayon stage that follows a tensor operation shares the
//! cores with a spinning thread. [`SPIN_COUNT`] keeps the spin long enough to bridge the gaps
//! between the operators of one network pass and short enough to end before the next CPU stage.
//!
//! libgomp reads its environment once, in its own initialiser, before `main` runs, and glibc
//! resets the environment to the one the process started with after the executable's
//! pre-initialisers (a variable set there is lost). So [`bound_spin`] starts the program again
//! with the variable set, once.

use std::ffi::OsString;

/// The spin count rhands sets when the user has set neither `GOMP_SPINCOUNT` nor
/// `OMP_WAIT_POLICY` (libgomp's unit: busy-wait iterations; by libgomp's own estimate about 100
/// per microsecond, so about 0.3 ms).
pub const SPIN_COUNT: &str = "30000";

/// The variable that bounds libgomp's spin.
pub const SPIN_VAR: &str = "GOMP_SPINCOUNT";
/// OpenMP's wait policy; when the user sets it, rhands leaves the spin to it.
pub const POLICY_VAR: &str = "OMP_WAIT_POLICY";

/// Whether this process should be started again with [`SPIN_COUNT`]: neither variable is set
/// (a user's choice wins, and a restarted process has [`SPIN_VAR`], so it never loops).
pub fn needs_bound(spin: Option<OsString>, policy: Option<OsString>) -> bool {
    spin.is_none() && policy.is_none()
}

/// Replaces this process by the same executable with the same arguments and `GOMP_SPINCOUNT` set
/// to [`SPIN_COUNT`], when [`needs_bound`] says so; call it first thing in `main`, before any
/// output. Returns only when nothing was to be done (`None`) or the restart failed (the error;
/// the caller goes on with libgomp's default).
pub fn bound_spin() -> Option<std::io::Error> {
    if !needs_bound(std::env::var_os(SPIN_VAR), std::env::var_os(POLICY_VAR)) {
        return None;
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        let exe = match std::env::current_exe() {
            Ok(e) => e,
            Err(e) => return Some(e),
        };
        let mut args = std::env::args_os();
        let mut cmd = std::process::Command::new(exe);
        if let Some(arg0) = args.next() {
            cmd.arg0(arg0);
        }
        Some(cmd.args(args).env(SPIN_VAR, SPIN_COUNT).exec())
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// The OpenMP wait settings as this process sees them, for benchmark tables:
/// e.g. `"GOMP_SPINCOUNT 30000, OMP_WAIT_POLICY unset"`.
pub fn wait_settings() -> String {
    let get = |k: &str| std::env::var(k).unwrap_or_else(|_| "unset".into());
    format!("{SPIN_VAR} {}, {POLICY_VAR} {}", get(SPIN_VAR), get(POLICY_VAR))
}

#[cfg(test)]
mod tests {
    use super::needs_bound;

    /// Only a process with neither variable restarts; any setting of either (even empty) is the
    /// user's and is kept.
    #[test]
    fn a_users_setting_wins() {
        assert!(needs_bound(None, None));
        assert!(!needs_bound(Some("777".into()), None));
        assert!(!needs_bound(Some("".into()), None));
        assert!(!needs_bound(None, Some("passive".into())));
        assert!(!needs_bound(Some("5".into()), Some("active".into())));
    }
}
