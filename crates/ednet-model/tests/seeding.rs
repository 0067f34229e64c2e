//! Seeded initialisation. The backend's random generator is global, so this test lives in
//! its own test binary: no other test may draw random numbers while it runs.

use burn::tensor::Device;
use ednet_model::{EdNet, EdNetConfig};

#[test]
fn seeded_networks_are_identical_and_seeds_matter() {
    let device = Device::flex();
    let config = EdNetConfig::default();
    let first = |m: &EdNet| m.conv1.conv.weight.val().into_data();
    let a = EdNet::new_seeded(&config, &device, 7);
    let b = EdNet::new_seeded(&config, &device, 7);
    let c = EdNet::new_seeded(&config, &device, 8);
    assert_eq!(first(&a), first(&b));
    assert_eq!(
        a.res_submodule_0
            .as_ref()
            .unwrap()
            .hourglass
            .res
            .weight
            .val()
            .into_data(),
        b.res_submodule_0
            .as_ref()
            .unwrap()
            .hourglass
            .res
            .weight
            .val()
            .into_data()
    );
    assert_ne!(first(&a), first(&c));
}
