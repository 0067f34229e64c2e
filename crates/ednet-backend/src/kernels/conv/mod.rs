//! Convolutions (no groups) on contiguous f32 values, 2-D ones as 3-D with depth 1.
//!
//! - [`geometry`]: the shape of one convolution and the tiles of output positions every
//!   kernel here works by; [`columns`]: a tile's unfolded input (im2col).
//! - [`forward`], [`weight_grad`] and [`adjoint`] (a transposed convolution, or a
//!   convolution's input gradient): each the general im2col + matrix-product kernel and the
//!   dispatch to the special cases below.
//! - [`winograd`] (3 x 3, stride 1), [`depth_slices`] (3-D kernels, each input depth slice
//!   unfolded once) and `few_tiles` (small maps, whose products are split by channel too).
//!
//! Dependencies run one way: the three dispatching modules use the special cases, and every
//! module uses `geometry` and `columns`, which use nothing else here.

pub mod adjoint;
pub(in crate::kernels) mod columns;
pub mod depth_slices;
mod few_tiles;
pub mod forward;
pub mod geometry;
pub mod weight_grad;
pub mod winograd;

pub use geometry::ConvGeometry;
