//! Fuzzes the PFM decoder: any bytes must give an image or an error, never a panic, and a
//! decoded image must re-encode to bytes that decode to the same samples.
#![no_main]

use ednet_data::pfm::{Endian, decode_pfm, encode_pfm};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(image) = decode_pfm(data) {
        assert_eq!(image.data.len(), image.width * image.height * image.channels);
        let bytes = encode_pfm(&image, Endian::Big).expect("a decoded image encodes");
        let again = decode_pfm(&bytes).expect("an encoded image decodes");
        assert_eq!(again.data.len(), image.data.len());
        assert!(again.data.iter().zip(&image.data).all(|(a, b)| a.to_bits() == b.to_bits()));
    }
});
