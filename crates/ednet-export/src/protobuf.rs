//! The protocol-buffer wire format, as far as ONNX files need it: varint, 32-bit and
//! length-delimited fields, written field by field into a byte buffer.

/// One protocol-buffer message under construction.
#[derive(Debug, Clone, Default)]
pub struct Message {
    bytes: Vec<u8>,
}

const VARINT: u8 = 0;
const LENGTH_DELIMITED: u8 = 2;
const FIXED32: u8 = 5;

fn push_varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8 & 0x7f) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

impl Message {
    /// An empty message.
    pub fn new() -> Self {
        Self::default()
    }

    /// The encoded message.
    pub fn into_bytes(self) -> Vec<u8> {
        self.bytes
    }

    /// Encoded length in bytes.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// Whether nothing was written.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    fn key(&mut self, field: u32, wire_type: u8) {
        push_varint(
            &mut self.bytes,
            (u64::from(field) << 3) | u64::from(wire_type),
        );
    }

    /// An `int64` / `int32` / enum field (negative values take ten bytes, as protobuf's
    /// two's-complement varint encoding has them).
    pub fn int(&mut self, field: u32, value: i64) -> &mut Self {
        self.key(field, VARINT);
        push_varint(&mut self.bytes, value as u64);
        self
    }

    /// Each of `values` as one occurrence of a repeated `int64` field.
    pub fn ints(&mut self, field: u32, values: &[i64]) -> &mut Self {
        for &v in values {
            self.int(field, v);
        }
        self
    }

    /// A `float` field.
    pub fn float(&mut self, field: u32, value: f32) -> &mut Self {
        self.key(field, FIXED32);
        self.bytes.extend_from_slice(&value.to_le_bytes());
        self
    }

    /// A `bytes` field.
    pub fn bytes(&mut self, field: u32, value: &[u8]) -> &mut Self {
        self.key(field, LENGTH_DELIMITED);
        push_varint(&mut self.bytes, value.len() as u64);
        self.bytes.extend_from_slice(value);
        self
    }

    /// A `string` field.
    pub fn string(&mut self, field: u32, value: &str) -> &mut Self {
        self.bytes(field, value.as_bytes())
    }

    /// A nested message field.
    pub fn message(&mut self, field: u32, value: &Message) -> &mut Self {
        self.bytes(field, &value.bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_follow_the_wire_format() {
        // The protocol-buffer documentation's own examples: field 1 = 150 is 08 96 01, field
        // 2 = "testing" is 12 07 74 65 73 74 69 6e 67.
        let mut m = Message::new();
        m.int(1, 150);
        assert_eq!(m.clone().into_bytes(), [0x08, 0x96, 0x01]);
        let mut s = Message::new();
        s.string(2, "testing");
        assert_eq!(
            s.into_bytes(),
            [0x12, 0x07, 0x74, 0x65, 0x73, 0x74, 0x69, 0x6e, 0x67]
        );
        // A negative int64 is ten bytes of two's complement; a float is four little-endian bytes.
        let mut n = Message::new();
        n.int(3, -1);
        let bytes = n.into_bytes();
        assert_eq!(bytes.len(), 11);
        assert_eq!(bytes[0], 3 << 3);
        assert!(bytes[1..10].iter().all(|&b| b == 0xff) && bytes[10] == 0x01);
        let mut f = Message::new();
        f.float(2, 1.5);
        assert_eq!(f.into_bytes(), [0x15, 0x00, 0x00, 0xc0, 0x3f]);
        // A nested message is length-delimited.
        let mut outer = Message::new();
        outer.message(7, &m);
        assert_eq!(outer.into_bytes(), [0x3a, 0x03, 0x08, 0x96, 0x01]);
    }
}
