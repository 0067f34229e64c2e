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

/// Loading weights into a fresh network draws its lazily initialised parameters from the
/// process's generator before replacing them; a network seeded on another thread meanwhile
/// (a second run in the same process) must still be the seed's network.
#[test]
fn a_seeded_network_beside_a_loading_thread_is_the_seeds_network() {
    use ednet_model::weights::{load_weights, pytorch_safetensors_bytes, save_pytorch_safetensors};
    let device = Device::flex();
    let config = EdNetConfig::default();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("weights.safetensors");
    save_pytorch_safetensors(&EdNet::new_seeded(&config, &device, 3), &path).unwrap();
    let seeded = || pytorch_safetensors_bytes(&EdNet::new_seeded(&config, &device, 7)).unwrap();
    let expected = seeded();
    let stop = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|scope| {
        scope.spawn(|| {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                load_weights(EdNet::new(&config, &device), &path).unwrap();
            }
        });
        for round in 0..2 {
            assert!(
                seeded() == expected,
                "round {round}: another network than the seed's"
            );
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
    });
}
