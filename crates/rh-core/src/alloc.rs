//! The C allocator's settings for the tensor engine's working set (`docs/ARCHITECTURE.md`,
//! "Allocator").
//!
//! libtorch allocates every tensor through `posix_memalign`; a network pass frees and
//! reallocates tensors of a few to a few tens of MB many times a second. With glibc's defaults
//! such blocks go back to the kernel when freed (`mmap`ped blocks are unmapped; the top of the
//! heap is trimmed once more than twice the current mapping threshold is free), so every pass
//! page-faults and zeroes the same memory again: a third of the CPU time of rendering the
//! distillation basis was the kernel's. [`keep_freed_memory`] tells glibc to serve blocks up to
//! 32 MiB from the heap and to keep up to 1 GiB of freed memory for reuse. Other C libraries are
//! left as they are.

/// Largest block served from the heap rather than by `mmap` (glibc's upper bound for it).
pub const MMAP_THRESHOLD: usize = 32 << 20;
/// Free memory at the top of the heap kept rather than returned to the kernel.
pub const TRIM_THRESHOLD: usize = 1 << 30;
/// Extra memory asked for whenever the heap grows.
pub const TOP_PAD: usize = 64 << 20;

/// Applies the settings above to glibc's allocator (call once, first thing in `main`, before
/// threads start). Returns whether all three were accepted; `false` on other C libraries.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let set = |param: libc::c_int, value: usize| {
            let value = libc::c_int::try_from(value).unwrap_or(libc::c_int::MAX);
            // SAFETY: `mallopt` only reads its two integer arguments and changes the allocator's
            // tunables under its own lock; it is callable at any time and touches no memory of
            // ours.
            unsafe { libc::mallopt(param, value) == 1 }
        };
        let mmap = set(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        let trim = set(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
        let pad = set(libc::M_TOP_PAD, TOP_PAD);
        mmap && trim && pad
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    /// glibc accepts every setting (on other C libraries nothing is set).
    #[test]
    fn glibc_takes_the_settings() {
        assert_eq!(super::keep_freed_memory(), cfg!(all(target_os = "linux", target_env = "gnu")));
    }
}
