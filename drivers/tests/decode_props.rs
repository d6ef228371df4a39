//! Property tests of the CAN frame decoder over arbitrary frames and mappings.

use drivers::can::{
    ByteOrder, CanConfig, Encoding, FieldMapping, FrameDecoder, JointSource, RawFrame, Rejection,
};
use proptest::prelude::*;

fn arb_mapping() -> impl Strategy<Value = FieldMapping> {
    (
        any::<bool>(),
        0u32..0x800,
        1usize..=8,
        any::<bool>(),
        any::<bool>(),
        any::<bool>(),
        prop_oneof![Just(None), (1.0f64..1e6).prop_map(Some)],
    )
        .prop_flat_map(|(extended, id, width, signed, big, f32_, unwrap)| {
            let width = if f32_ { 4 } else { width };
            (0..=8 - width).prop_map(move |byte_offset| FieldMapping {
                id,
                extended,
                byte_offset,
                width,
                signed,
                byte_order: if big { ByteOrder::Big } else { ByteOrder::Little },
                encoding: if f32_ { Encoding::F32 } else { Encoding::Integer },
                scale: 0.001,
                offset_rad: 0.25,
                unwrap_period: unwrap,
            })
        })
}

fn config(mappings: &[FieldMapping]) -> CanConfig {
    CanConfig {
        interface: "vcan0".into(),
        fd: false,
        kernel_filter: true,
        reconnect_min_ms: 50,
        reconnect_max_ms: 2000,
        joints: mappings.iter().cloned().map(JointSource::Custom).collect(),
    }
}

/// The bytes of `raw` laid out as `m` describes.
fn encode(m: &FieldMapping, raw: u64) -> Vec<u8> {
    let mut data = vec![0xA5u8; m.byte_offset + m.width];
    for (i, &byte) in raw.to_le_bytes()[..m.width].iter().enumerate() {
        let at = match m.byte_order {
            ByteOrder::Little => m.byte_offset + i,
            ByteOrder::Big => m.byte_offset + m.width - 1 - i,
        };
        data[at] = byte;
    }
    data
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Any frame either yields exactly one finite reading per joint its id carries, or is
    /// rejected with a reason and yields nothing; nothing panics.
    #[test]
    fn every_frame_is_decoded_or_rejected(
        mappings in prop::collection::vec(arb_mapping(), 1..6),
        id_word in any::<u32>(),
        payload in prop::collection::vec(any::<u8>(), 0..=64),
        steer_to_known_id in any::<bool>(),
    ) {
        let Ok(mut decoder) = FrameDecoder::from_config(&config(&mappings)) else {
            // Random mappings may overlap; those configs are refused up front.
            return Ok(());
        };
        // Half the time aim at a configured id so the data path is exercised, not just lookup.
        let id_word = if steer_to_known_id { mappings[0].id_word() } else { id_word };
        let mut out = Vec::new();
        match decoder.decode(&RawFrame::new(id_word, &payload, 7), &mut out) {
            Ok(()) => {
                let carried = mappings.iter().filter(|m| m.id_word() == id_word).count();
                prop_assert!(carried > 0);
                prop_assert_eq!(out.len(), carried);
                for r in &out {
                    prop_assert!(r.q_rad.is_finite());
                    prop_assert_eq!(r.time_ns, 7);
                    prop_assert_eq!(mappings[r.joint].id_word(), id_word);
                }
            }
            Err(reason) => {
                prop_assert!(out.is_empty());
                prop_assert!(!reason.to_string().is_empty());
                if let Rejection::WrongLength { needed, len, .. } = reason {
                    prop_assert!(needed > len);
                }
            }
        }
    }

    /// An integer written in a mapping's layout decodes to `raw·scale + offset`.
    #[test]
    fn integers_round_trip_through_any_layout(m in arb_mapping(), bits in any::<u64>()) {
        let m = FieldMapping { encoding: Encoding::Integer, unwrap_period: None, ..m };
        // Draw a value in the field's range, then write its (two's complement) bits.
        let shift = 64 - 8 * m.width as u32;
        let (value, written) = if m.signed {
            let v = (bits as i64) >> shift;
            (v as f64, v as u64)
        } else {
            let v = bits >> shift;
            (v as f64, v)
        };
        let expected = value;
        let mut decoder = FrameDecoder::from_config(&config(std::slice::from_ref(&m))).unwrap();
        let mut out = Vec::new();
        decoder.decode(&RawFrame::new(m.id_word(), &encode(&m, written), 0), &mut out).unwrap();
        prop_assert_eq!(out[0].q_rad, expected * m.scale + m.offset_rad);
    }
}
