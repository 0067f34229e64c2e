//! A raw pointer to an output buffer that parallel tasks write in disjoint parts.

/// A raw pointer to a buffer shared by tasks that write disjoint parts of it: each user says
/// in a `SAFETY` comment why its tasks' parts are disjoint.
#[derive(Clone, Copy)]
pub(super) struct SharedPtr(pub(super) *mut f32);

// SAFETY: only used to write disjoint parts from different threads.
unsafe impl Send for SharedPtr {}
unsafe impl Sync for SharedPtr {}

impl SharedPtr {
    /// The pointer (a method, so that closures capture the whole `Sync` wrapper).
    pub(super) fn get(self) -> *mut f32 {
        self.0
    }
}
