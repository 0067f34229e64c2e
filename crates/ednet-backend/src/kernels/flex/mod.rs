//! The kernels bound to burn-flex tensors: which tensors they apply to, and each kernel
//! recorded as one autodiff operation with its own backward on `Autodiff<Flex>`.

pub(in crate::kernels) mod conv;
pub(in crate::kernels) mod cost_volume;
pub(in crate::kernels) mod operand;
pub(in crate::kernels) mod pointwise;
