//! glibc's allocator settings for the network's working set: tensors of tens to hundreds of
//! megabytes, allocated and freed many times per pass, between many small blocks.
//!
//! - [`keep_freed_memory`]: large blocks come from the heap and freed memory stays there for
//!   reuse. Otherwise glibc serves each such block with a fresh `mmap` and returns it when
//!   freed, so every layer pays for page faults, zeroing and TLB shootdowns (a large share
//!   of a training step's CPU time spent in the kernel).
//! - [`restart_without_thread_cache`]: the heap's freed space then coalesces again. glibc's
//!   per-thread cache keeps up to seven freed small blocks of each size class where they lie,
//!   still in use as far as the heap is concerned; scattered between the freed tensors, they
//!   keep those from merging, so a later pass fits its tensors into the gaps differently and
//!   grows the heap (measured in `docs/benchmarks/runs/`: repeated passes of a large input's
//!   inference). The cache can only be turned off when a program starts,
//!   through the `GLIBC_TUNABLES` environment variable, so the binaries restart themselves
//!   once with it set.

/// The `GLIBC_TUNABLES` entry that turns glibc's per-thread cache of freed blocks off.
pub const THREAD_CACHE_OFF: &str = "glibc.malloc.tcache_count=0";

/// Makes glibc's allocator serve large blocks from its heaps and keep freed memory for reuse
/// instead of returning it to the system after each use (a no-op elsewhere). Returns whether
/// all three settings were accepted. The memory kept is what the process needed at its peak,
/// plus what the heap's fragmentation leaves unused between its blocks (measured in
/// `docs/benchmarks/runs/`: repeated passes of a large input's inference).
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // 1 GiB: above any single tensor.
        const LARGE: libc::c_int = 1 << 30;
        // SAFETY: mallopt only changes allocator parameters; called before the heavy work.
        unsafe {
            // Large blocks from the heap rather than fresh mappings; never give the heap's free
            // top back (-1 disables trimming); one arena, because blocks above a thread arena's
            // 64 MB are mapped and unmapped each time whatever the threshold.
            libc::mallopt(libc::M_MMAP_THRESHOLD, LARGE) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, -1) == 1
                && libc::mallopt(libc::M_ARENA_MAX, 1) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// Restarts this program (the same process, arguments and environment, by `exec`) with
/// glibc's per-thread cache of freed blocks turned off ([`THREAD_CACHE_OFF`] added to
/// `GLIBC_TUNABLES`), and so does not return, on Linux with glibc. Returns `Ok` without
/// restarting when `GLIBC_TUNABLES` already sets the cache's size (as after the restart, or
/// when a user chose a size: `GLIBC_TUNABLES=glibc.malloc.tcache_count=7` keeps glibc's
/// default), in a set-user-ID or otherwise secure-mode program (whose tunables glibc
/// restricts) and on other systems; an error when the restart failed, and the program can
/// go on as it is. Call it first in `main`, before any thread starts.
pub fn restart_without_thread_cache() -> std::io::Result<()> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::unix::process::CommandExt;

        // SAFETY: getauxval only reads the auxiliary vector the kernel gave this process.
        if unsafe { libc::getauxval(libc::AT_SECURE) } != 0 {
            // A set-user-ID program: glibc may drop the variable, and it would restart forever.
            return Ok(());
        }
        let current = std::env::var_os("GLIBC_TUNABLES");
        let Some(tunables) = tunables_without_thread_cache(current.as_deref()) else {
            return Ok(());
        };
        let mut args = std::env::args_os();
        let mut program = std::process::Command::new(std::env::current_exe()?);
        if let Some(name) = args.next() {
            program.arg0(name);
        }
        // `exec` returns only if it failed.
        Err(program.args(args).env("GLIBC_TUNABLES", tunables).exec())
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        Ok(())
    }
}

/// The `GLIBC_TUNABLES` value that turns the thread cache off beside the `current` value's
/// entries, or `None` when `current` sets the cache's size already (whatever to).
pub fn tunables_without_thread_cache(
    current: Option<&std::ffi::OsStr>,
) -> Option<std::ffi::OsString> {
    let (name, _) = THREAD_CACHE_OFF.split_once('=')?;
    let Some(current) = current.filter(|c| !c.is_empty()) else {
        return Some(THREAD_CACHE_OFF.into());
    };
    let sets_cache_size = current
        .as_encoded_bytes()
        .split(|&b| b == b':')
        .any(|entry| entry.split(|&b| b == b'=').next() == Some(name.as_bytes()));
    if sets_cache_size {
        return None;
    }
    let mut tunables = current.to_os_string();
    tunables.push(":");
    tunables.push(THREAD_CACHE_OFF);
    Some(tunables)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::OsStr;

    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_accepts_the_allocator_settings() {
        assert!(keep_freed_memory());
        // Memory still comes and goes as usual.
        let block = vec![1u8; 200 << 20];
        assert_eq!(block.iter().map(|&b| b as usize).sum::<usize>(), 200 << 20);
    }

    #[test]
    fn the_thread_cache_entry_joins_other_tunables() {
        let off = |current: Option<&str>| {
            tunables_without_thread_cache(current.map(OsStr::new)).map(|t| t.into_string().unwrap())
        };
        assert_eq!(off(None).as_deref(), Some("glibc.malloc.tcache_count=0"));
        assert_eq!(
            off(Some("")).as_deref(),
            Some("glibc.malloc.tcache_count=0")
        );
        assert_eq!(
            off(Some("glibc.malloc.hugetlb=1")).as_deref(),
            Some("glibc.malloc.hugetlb=1:glibc.malloc.tcache_count=0")
        );
        // A size already chosen, by the restart or by the user, is kept.
        assert_eq!(off(Some("glibc.malloc.tcache_count=0")), None);
        assert_eq!(
            off(Some("glibc.malloc.hugetlb=1:glibc.malloc.tcache_count=7")),
            None
        );
        // Other tcache tunables are not its size.
        assert_eq!(
            off(Some("glibc.malloc.tcache_max=64")).as_deref(),
            Some("glibc.malloc.tcache_max=64:glibc.malloc.tcache_count=0")
        );
    }
}
