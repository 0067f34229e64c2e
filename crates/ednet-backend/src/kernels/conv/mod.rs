//! Convolutions (no groups) on contiguous f32 values, 2-D ones as 3-D with depth 1.
//!
//! - [`geometry`]: the shape of one convolution and the tiles of output positions every
//!   kernel here works by; [`columns`]: a tile's unfolded input (im2col).
//! - [`forward`], [`weight_grad`] and [`adjoint`] (a transposed convolution, or a
//!   convolution's input gradient): each the general im2col + matrix-product kernel and the
//!   dispatch to the special cases below.
//! - [`winograd`] (3 x 3, stride 1; in the plane of `3 x 3 x 3` kernels too, for inference),
//!   [`depth_slices`] (3-D kernels, each input depth slice unfolded once) and `few_tiles`
//!   (small maps, whose products are split by channel too).
//! - `product`: one matrix product of strided views, the call every kernel's products go
//!   through.
//!
//! Dependencies run one way: the three dispatching modules use the special cases, and every
//! module uses `geometry`, `columns` and `product`, which use nothing else here.

pub mod adjoint;
pub(in crate::kernels) mod columns;
pub mod depth_slices;
mod few_tiles;
pub mod forward;
pub mod geometry;
pub(in crate::kernels) mod product;
pub mod weight_grad;
pub mod winograd;

pub use geometry::ConvGeometry;
