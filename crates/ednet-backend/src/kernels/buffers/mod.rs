//! Output buffers of the kernels: written without being zero-filled first, and shared by
//! parallel tasks that write disjoint parts of them; partial sums added up in order; scratch
//! space kept by a thread outside the allocator's heap.

mod disjoint;
mod partial_sums;
mod scratch;
pub(in crate::kernels) mod uninit;

pub(in crate::kernels) use disjoint::DisjointOut;
pub(in crate::kernels) use partial_sums::sum_in_order;
pub(in crate::kernels) use scratch::Scratch;
