//! The eval-mode forward of every variant on the GPU against burn-flex, on one pair of
//! 64 x 128 (the step test's crop; a batch of two takes twice the time on a software device,
//! and a batch of two through every layer is the step test's training forward). They take their turns after the step test ([`SERIAL`]), which has CubeCL
//! compile the network's kernels first.

use ednet_model::Variant;

use crate::network::{eval_forward_agrees, gpu};
use crate::training::SERIAL;

/// One test per variant, so that a failure names it.
macro_rules! eval_forward_tests {
    ($($test:ident: $variant:ident;)*) => {
        $(
            #[test]
            fn $test() {
                let Some(gpu) = gpu() else { return };
                let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
                eval_forward_agrees(&gpu, Variant::$variant, 1, (64, 128));
            }
        )*
        /// The variants the tests above run.
        const TESTED: &[Variant] = &[$(Variant::$variant),*];
    };
}

eval_forward_tests! {
    nrs_predicts_on_the_gpu_what_it_predicts_on_the_cpu: Nrs;
    nrco_predicts_on_the_gpu_what_it_predicts_on_the_cpu: NrCo;
    nr_predicts_on_the_gpu_what_it_predicts_on_the_cpu: Nr;
    na_predicts_on_the_gpu_what_it_predicts_on_the_cpu: Na;
    ns_predicts_on_the_gpu_what_it_predicts_on_the_cpu: Ns;
    f_predicts_on_the_gpu_what_it_predicts_on_the_cpu: F;
}

#[test]
fn every_variant_has_its_gpu_forward_test() {
    assert_eq!(TESTED, Variant::ALL);
}
