//! Fuzzes the KITTI 16-bit PNG disparity decoder: any bytes give a map or an error, never a
//! panic; a decoded map re-encodes losslessly.
#![no_main]

use ednet_data::disparity::{decode_kitti_disparity, encode_kitti_disparity};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(map) = decode_kitti_disparity(data) {
        assert_eq!(map.data.len(), map.width * map.height);
        let bytes = encode_kitti_disparity(&map).expect("a decoded map encodes");
        assert_eq!(decode_kitti_disparity(&bytes).expect("re-decodes"), map);
    }
});
