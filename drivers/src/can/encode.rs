//! The inverse of [`super::decode`]: joint readings to CAN payloads, for the synthetic
//! encoder publishers and tests. A frame carries every joint mapped to its id.

use super::config::{ByteOrder, CanConfig, ConfigError, Encoding, FieldMapping, CLASSIC_MAX_LEN};

/// One frame to send: the kernel id word (with `CAN_EFF_FLAG` for 29-bit ids) and payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodedFrame {
    /// Identifier with `CAN_EFF_FLAG` when extended.
    pub id_word: u32,
    /// Payload: at least 8 bytes (classic frames are sent full, as CANopen and ODrive do),
    /// more when a field of an FD mapping lies beyond byte 8.
    pub data: Vec<u8>,
}

/// Encodes joint readings into the frames a configuration decodes.
#[derive(Debug, Clone)]
pub struct FrameEncoder {
    mappings: Vec<FieldMapping>,
    /// Distinct id words in first-use order, with the joints each carries.
    frames: Vec<(u32, Vec<usize>)>,
}

impl FrameEncoder {
    /// An encoder for a valid configuration.
    pub fn from_config(config: &CanConfig) -> Result<Self, ConfigError> {
        let mappings = config.validate()?;
        let mut frames: Vec<(u32, Vec<usize>)> = Vec::new();
        for (joint, m) in mappings.iter().enumerate() {
            match frames.iter_mut().find(|(id, _)| *id == m.id_word()) {
                Some((_, joints)) => joints.push(joint),
                None => frames.push((m.id_word(), vec![joint])),
            }
        }
        Ok(Self { mappings, frames })
    }

    /// The frames carrying motor readings `q` (one per joint, rad).
    pub fn encode(&self, q: &[f64]) -> Vec<EncodedFrame> {
        self.frames
            .iter()
            .map(|(id_word, joints)| {
                let len = joints
                    .iter()
                    .map(|&j| self.mappings[j].byte_offset + self.mappings[j].width)
                    .max()
                    .unwrap_or(0)
                    .max(CLASSIC_MAX_LEN);
                let mut data = vec![0u8; len];
                for &j in joints {
                    write_field(&self.mappings[j], q.get(j).copied().unwrap_or(0.0), &mut data);
                }
                EncodedFrame { id_word: *id_word, data }
            })
            .collect()
    }
}

/// Writes `q_rad` into `data` as `m` lays it out: `raw = (q − offset)/scale`, reduced modulo
/// `unwrap_period` for single-turn fields, rounded (integers, two's complement truncated to
/// the width) or rounded to f32.
fn write_field(m: &FieldMapping, q_rad: f64, data: &mut [u8]) {
    let mut raw = (q_rad - m.offset_rad) / m.scale;
    if let Some(period) = m.unwrap_period {
        raw = raw.rem_euclid(period);
    }
    let bits: u64 = match m.encoding {
        Encoding::F32 => u64::from((raw as f32).to_bits()),
        Encoding::Integer => (raw.round() as i64) as u64,
    };
    for (i, &byte) in bits.to_le_bytes()[..m.width].iter().enumerate() {
        let at = match m.byte_order {
            ByteOrder::Little => m.byte_offset + i,
            ByteOrder::Big => m.byte_offset + m.width - 1 - i,
        };
        data[at] = byte;
    }
}
