//! The eval-mode forward of every variant on the GPU against burn-flex, on the step test's
//! batch size and crop (two pairs of 64 x 128). The convolutions then have the shapes that
//! the step test ([`crate::gradients`]) has CubeCL tune in its forward pass, so these tests
//! take their turns after it ([`SERIAL`]) and reuse that tuning; on a batch of one they had
//! shapes of their own, and the first of them (EDNet-F) spent 717 s tuning beside the step
//! test on lavapipe.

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
                eval_forward_agrees(&gpu, Variant::$variant, 2, (64, 128));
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
