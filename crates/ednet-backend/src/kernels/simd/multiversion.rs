//! Functions compiled for the widest vector unit the CPU has, with a plain body beside them.

/// Defines `unsafe fn $name(args)`, which runs `body` compiled for AVX-512 or AVX2 as
/// [`super::level::simd_level`] says (the widest the CPU has unless `EDNET_SIMD`
/// names another), and `unsafe fn $plain(args)`, the body itself (always
/// inlined, so that each build compiles it with its own instructions).
macro_rules! multiversioned {
    (
        $(#[$meta:meta])*
        $vis:vis unsafe fn $name:ident($($arg:ident: $ty:ty),* $(,)?) / $plain:ident $body:block
    ) => {
        #[doc = concat!("[`", stringify!($name), "`] for any CPU: its body, always inlined.")]
        ///
        /// # Safety
        /// As the multiversioned function's.
        #[inline(always)]
        $vis unsafe fn $plain($($arg: $ty),*) $body

        $(#[$meta])*
        $vis unsafe fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($arg: $ty),*) {
                    // SAFETY: the caller's contract, passed on.
                    unsafe { $plain($($arg),*) }
                }
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) {
                    // SAFETY: the caller's contract, passed on.
                    unsafe { $plain($($arg),*) }
                }
                match $crate::kernels::simd::level::simd_level() {
                    // SAFETY: the level is one the CPU has (`SimdLevel::is_available`); the
                    // rest is the caller's contract.
                    $crate::kernels::simd::level::SimdLevel::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    $crate::kernels::simd::level::SimdLevel::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::kernels::simd::level::SimdLevel::Plain => {}
                }
            }
            // SAFETY: the caller's contract, passed on.
            unsafe { $plain($($arg),*) }
        }
    };
}
pub(in crate::kernels) use multiversioned;
