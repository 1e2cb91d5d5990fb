//! The process heap as the C allocator sees it: what status reports of it, and handing freed
//! memory back to the kernel once a run is done.
//!
//! Rust's global allocator here is the system one (glibc's malloc on the vehicle's Linux).
//! Between runs the agent frees most of what a run used (voxel maps, the change filter's
//! images), but glibc keeps freed blocks inside its arenas, and with several threads
//! allocating (mission, fusion, archive, recorder, change worker) the free space is scattered
//! across arenas: resident memory then creeps up run after run although the live heap does
//! not. [`trim`] returns the free pages of every arena (`malloc_trim(0)`); the agent calls it
//! when a run has been finished. [`entries`] shows the live heap, the free space the
//! allocator holds and its mmapped blocks, so that a growing RSS can be told apart from a
//! growing heap.
//!
//! On other C libraries both are no-ops (no counters).

use ipc_types::CounterEntry;

/// Status counters `heap_in_use_bytes`, `heap_free_bytes` (free space held by the allocator)
/// and `heap_mmapped_bytes`; empty where the C library is not glibc.
pub fn entries() -> Vec<CounterEntry> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallinfo2 only reads the allocator's statistics (it takes the arena locks).
        let m = unsafe { libc::mallinfo2() };
        let entry = |name: &str, v: usize| CounterEntry { name: name.into(), count: v as u64 };
        vec![
            entry("heap_in_use_bytes", m.uordblks + m.hblkhd),
            entry("heap_free_bytes", m.fordblks),
            entry("heap_mmapped_bytes", m.hblkhd),
        ]
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        Vec::new()
    }
}

/// Returns the allocator's free memory to the kernel; whether any was released.
pub fn trim() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: malloc_trim only releases free pages; live allocations are untouched.
        unsafe { libc::malloc_trim(0) == 1 }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn live_heap_counts_a_live_allocation_and_not_a_freed_one() {
        let in_use = || entries().iter().find(|e| e.name == "heap_in_use_bytes").map(|e| e.count).unwrap();
        let before = in_use();
        // 1 GiB, zeroed by mmap and never touched: counted, costs no memory. Tests running
        // beside this one allocate far less in between.
        let block = vec![0u8; 1 << 30];
        let during = in_use();
        assert!(during >= before + (1000 << 20), "1 GiB live: {before} -> {during}");
        drop(block);
        trim();
        let after = in_use();
        assert!(after + (1000 << 20) <= during, "freed: {during} -> {after}");
    }
}
