//! The messages of [`super::super::messages`] as bytes, for a transport that carries
//! bytes (Zenoh): the same `#[repr(C)]` values, little-endian, header first, then the
//! payload. Every length is checked on the way in, and the layout version before
//! anything else is read: nothing from the wire is used before it holds.

use super::super::messages::{
    BatchHeader, Credits, CreditsHeader, LAYOUT_VERSION, MAX_ACTORS, SlotCredit, WeightsHeader,
};
use crate::{RecordLayout, RecordSlice};
use std::mem::size_of;

#[cfg(not(target_endian = "little"))]
compile_error!("the wire format is little-endian: a big-endian host would need byte swaps");

/// Why received bytes are not a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Shorter than the message's header.
    #[error("{len} bytes, shorter than the {need}-byte header")]
    Short {
        /// Bytes received.
        len: usize,
        /// Bytes the header needs.
        need: usize,
    },
    /// Another message layout: the peer was built from another version.
    #[error("message layout {found}, this side speaks {LAYOUT_VERSION}")]
    Layout {
        /// The layout version found.
        found: u32,
    },
    /// The payload is not what the header announces.
    #[error("{len} payload bytes where the header announces {count} items of {item} bytes")]
    Length {
        /// Payload bytes received.
        len: usize,
        /// Items the header announces.
        count: u64,
        /// Bytes per item.
        item: usize,
    },
    /// Credits for more slots than any run has.
    #[error("credits for {slots} slots, more than a run can have ({MAX_ACTORS})")]
    Slots {
        /// The slot count announced.
        slots: u32,
    },
}

/// Plain data that every bit pattern is a valid value of (integers and floats only,
/// `#[repr(C)]`, no padding the compiler may leave undefined).
///
/// # Safety
/// Implement only for `#[repr(C)]` types of integer and float fields without padding.
unsafe trait Pod: Copy + Default {}

// SAFETY: each is `#[repr(C)]` with only u32/u64/f32/f64 fields (arrays of them), laid
// out without padding (the offsets are checked against the Python actor's in tests).
unsafe impl Pod for BatchHeader {}
// SAFETY: as above.
unsafe impl Pod for WeightsHeader {}
// SAFETY: as above.
unsafe impl Pod for CreditsHeader {}
// SAFETY: as above.
unsafe impl Pod for SlotCredit {}
// SAFETY: a float.
unsafe impl Pod for f32 {}
// SAFETY: a byte.
unsafe impl Pod for u8 {}

fn bytes_of<T: Pod>(values: &[T]) -> &[u8] {
    // SAFETY: T is plain data; the slice covers exactly the values' bytes.
    unsafe {
        std::slice::from_raw_parts(values.as_ptr().cast::<u8>(), std::mem::size_of_val(values))
    }
}

/// Reads one `T` from the start of `bytes` (which must hold it), unaligned.
fn read<T: Pod>(bytes: &[u8]) -> T {
    assert!(bytes.len() >= size_of::<T>());
    // SAFETY: the length was checked; any bit pattern is a valid T; unaligned read.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) }
}

/// Reads `count` values of `T` from `bytes` (exactly their length) into `out`.
fn read_all<T: Pod>(bytes: &[u8], out: &mut Vec<T>) {
    let count = bytes.len() / size_of::<T>();
    out.clear();
    out.reserve(count);
    // SAFETY: `out` has room for `count` values; the bytes are copied into it whole,
    // and any bit pattern is a valid T.
    unsafe {
        std::ptr::copy_nonoverlapping(
            bytes.as_ptr(),
            out.as_mut_ptr().cast::<u8>(),
            count * size_of::<T>(),
        );
        out.set_len(count);
    }
}

/// The layout version every message starts with, checked first.
fn check_layout(bytes: &[u8], need: usize) -> Result<(), DecodeError> {
    if bytes.len() < 4 {
        return Err(DecodeError::Short {
            len: bytes.len(),
            need,
        });
    }
    let found = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
    if found != LAYOUT_VERSION {
        return Err(DecodeError::Layout { found });
    }
    if bytes.len() < need {
        return Err(DecodeError::Short {
            len: bytes.len(),
            need,
        });
    }
    Ok(())
}

/// The payload after a header of `need` bytes, which must be `count` items of `item`
/// bytes.
fn payload(bytes: &[u8], need: usize, count: u64, item: usize) -> Result<&[u8], DecodeError> {
    let rest = &bytes[need..];
    if (rest.len() / item) as u64 != count || !rest.len().is_multiple_of(item) {
        return Err(DecodeError::Length {
            len: rest.len(),
            count,
            item,
        });
    }
    Ok(rest)
}

/// Bytes of a batch: its header, then its records' words.
pub fn encode_batch(header: &BatchHeader, records: RecordSlice<'_>) -> Vec<u8> {
    let words = records.words();
    let mut out = Vec::with_capacity(size_of::<BatchHeader>() + std::mem::size_of_val(words));
    out.extend_from_slice(bytes_of(std::slice::from_ref(header)));
    out.extend_from_slice(bytes_of(words));
    out
}

/// A batch's header, and its records' words read into `words`: the header's `count`
/// records of the run's `layout`, or a [`DecodeError::Length`] (a peer of another
/// width sends records of another stride).
pub fn decode_batch(
    bytes: &[u8],
    layout: RecordLayout,
    words: &mut Vec<f32>,
) -> Result<BatchHeader, DecodeError> {
    let need = size_of::<BatchHeader>();
    check_layout(bytes, need)?;
    let header: BatchHeader = read(bytes);
    let rest = payload(bytes, need, u64::from(header.count), layout.bytes())?;
    read_all(rest, words);
    Ok(header)
}

/// Bytes of a weights broadcast: its header, then the flat parameters.
pub fn encode_weights(header: &WeightsHeader, params: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(size_of::<WeightsHeader>() + std::mem::size_of_val(params));
    out.extend_from_slice(bytes_of(std::slice::from_ref(header)));
    out.extend_from_slice(bytes_of(params));
    out
}

/// A weights broadcast's header, and its parameters read into `params`. The count is
/// what the bytes hold; the receiver checks it against its network.
pub fn decode_weights(bytes: &[u8], params: &mut Vec<f32>) -> Result<WeightsHeader, DecodeError> {
    let need = size_of::<WeightsHeader>();
    check_layout(bytes, need)?;
    let header: WeightsHeader = read(bytes);
    let rest = &bytes[need..];
    let count = (rest.len() / size_of::<f32>()) as u64;
    read_all(payload(bytes, need, count, size_of::<f32>())?, params);
    Ok(header)
}

/// Bytes of a credits message: its header (whose slot count is the slots'), then one
/// credit per slot.
pub fn encode_credits(header: &CreditsHeader, slots: &[SlotCredit]) -> Vec<u8> {
    let header = CreditsHeader {
        slots: slots.len() as u32,
        ..*header
    };
    let mut out = Vec::with_capacity(size_of::<CreditsHeader>() + std::mem::size_of_val(slots));
    out.extend_from_slice(bytes_of(std::slice::from_ref(&header)));
    out.extend_from_slice(bytes_of(slots));
    out
}

/// A credits message, which must hold exactly the slots its header announces (at most
/// [`MAX_ACTORS`]).
pub fn decode_credits(bytes: &[u8]) -> Result<Credits, DecodeError> {
    let need = size_of::<CreditsHeader>();
    check_layout(bytes, need)?;
    let header: CreditsHeader = read(bytes);
    if header.slots as usize > MAX_ACTORS {
        return Err(DecodeError::Slots {
            slots: header.slots,
        });
    }
    let mut slots = Vec::new();
    read_all(
        payload(
            bytes,
            need,
            u64::from(header.slots),
            size_of::<SlotCredit>(),
        )?,
        &mut slots,
    );
    Ok(Credits { header, slots })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Kind;
    use crate::{Records, Transition};

    /// Five records of `dim` values each, with edge values among them.
    fn batch_of(dim: usize) -> (BatchHeader, Records) {
        let layout = RecordLayout::new(dim).expect("fits");
        let mut records = Records::with_capacity(layout, 5);
        for i in 0..5u32 {
            let obs: Vec<f32> = (0..dim).map(|k| i as f32 - k as f32 * 1.5).collect();
            let next: Vec<f32> = (0..dim)
                .map(|k| [f32::MIN_POSITIVE, 2.0, -0.0, 1e30][k % 4])
                .collect();
            let t = Transition {
                action: i % 2,
                reward: 1.0,
                terminated: u8::from(i == 4),
                ..Transition::default()
            };
            records.push_fields(&t, &obs, &next);
        }
        let header = BatchHeader {
            layout: LAYOUT_VERSION,
            kind: Kind::Data as u32,
            actor: 3,
            generation: 9,
            node: [u64::MAX, 7],
            seq: 41,
            epsilon: 0.125,
            count: records.len() as u32,
            ..BatchHeader::default()
        };
        (header, records)
    }

    fn batch() -> (BatchHeader, Records) {
        batch_of(4)
    }

    #[test]
    fn the_messages_have_no_padding() {
        assert_eq!(
            size_of::<BatchHeader>(),
            4 * 4 + 16 + 6 * 8 + 8 + 2 * 4 + 8 + 6 * 4
        );
        assert_eq!(size_of::<WeightsHeader>(), 6 * 4 + 3 * 8);
        assert_eq!(size_of::<CreditsHeader>(), 4 * 4);
        assert_eq!(size_of::<SlotCredit>(), 8 + 16 + 8 + 16 + 4 + 4);
    }

    #[test]
    fn a_batch_survives_the_round_trip_bit_for_bit_at_any_width() {
        for dim in [1, 4, 8, 128, 4096] {
            let (header, records) = batch_of(dim);
            let bytes = encode_batch(&header, records.as_slice());
            assert_eq!(
                bytes.len(),
                size_of::<BatchHeader>() + 5 * records.layout().bytes()
            );
            let mut out = Vec::new();
            assert_eq!(decode_batch(&bytes, records.layout(), &mut out), Ok(header));
            let bits = |w: &[f32]| w.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&out), bits(records.as_slice().words()), "D = {dim}");
        }
    }

    #[test]
    fn a_batch_of_another_stride_is_refused_as_a_wrong_length() {
        // (Widths of one stride, 8 and 9 say, have batches of one length: what tells
        // them apart is the width the claim carries, which the learner checks.)
        let (header, records) = batch_of(8);
        let bytes = encode_batch(&header, records.as_slice());
        for run in [4, 6, 15, 128] {
            let layout = RecordLayout::new(run).expect("fits");
            assert!(matches!(
                decode_batch(&bytes, layout, &mut Vec::new()),
                Err(DecodeError::Length { count: 5, .. })
            ));
        }
    }

    #[test]
    fn weights_and_credits_survive_the_round_trip() {
        let header = WeightsHeader {
            layout: LAYOUT_VERSION,
            version: 12,
            updates: 99,
            ..WeightsHeader::default()
        };
        let params = [0.5f32, -2.0, f32::EPSILON];
        let mut out = Vec::new();
        let bytes = encode_weights(&header, &params);
        assert_eq!(decode_weights(&bytes, &mut out), Ok(header));
        assert_eq!(out, params);
        for slots in [0, 1, 3, MAX_ACTORS] {
            let mut credits = Credits::new(slots);
            credits.header.stop = 1;
            if let Some(last) = credits.slots.last_mut() {
                last.granted = u64::MAX;
                last.owner = [3, 4];
                last.refusal = 7;
            }
            assert_eq!(
                decode_credits(&encode_credits(&credits.header, &credits.slots)),
                Ok(credits)
            );
        }
    }

    #[test]
    fn short_misaligned_or_miscounted_bytes_and_other_layouts_are_refused() {
        let (header, records) = batch();
        let (layout, transitions) = (records.layout(), records.as_slice());
        let bytes = encode_batch(&header, transitions);
        let mut out = Vec::new();
        for cut in [0, 3, 4, size_of::<BatchHeader>() - 1] {
            assert!(
                matches!(
                    decode_batch(&bytes[..cut], layout, &mut out),
                    Err(DecodeError::Short { .. })
                ),
                "cut at {cut}"
            );
        }
        for cut in [bytes.len() - 1, bytes.len() - layout.bytes()] {
            assert!(matches!(
                decode_batch(&bytes[..cut], layout, &mut out),
                Err(DecodeError::Length { .. })
            ));
        }
        let mut lying = header;
        lying.count = u32::MAX;
        assert!(matches!(
            decode_batch(&encode_batch(&lying, transitions), layout, &mut out),
            Err(DecodeError::Length { .. })
        ));
        let mut other = header;
        other.layout = LAYOUT_VERSION + 1;
        assert_eq!(
            decode_batch(&encode_batch(&other, transitions), layout, &mut out),
            Err(DecodeError::Layout {
                found: LAYOUT_VERSION + 1
            })
        );
        let credits = encode_credits(&Credits::new(3).header, &Credits::new(3).slots);
        assert!(decode_credits(&credits[..credits.len() - 1]).is_err());
        let mut longer = credits.clone();
        longer.push(0);
        assert!(decode_credits(&longer).is_err());
        let mut one_more = credits.clone();
        one_more.extend_from_slice(&[0; size_of::<SlotCredit>()]);
        assert!(matches!(
            decode_credits(&one_more),
            Err(DecodeError::Length { count: 3, .. })
        ));
        let mut too_many = Credits::new(MAX_ACTORS + 1);
        too_many.header.slots = (MAX_ACTORS + 1) as u32;
        assert_eq!(
            decode_credits(&encode_credits(&too_many.header, &too_many.slots)),
            Err(DecodeError::Slots {
                slots: MAX_ACTORS as u32 + 1
            })
        );
        let weights = encode_weights(&WeightsHeader::default(), &[1.0]);
        assert!(matches!(
            decode_weights(&weights, &mut Vec::new()),
            Err(DecodeError::Layout { found: 0 })
        ));
        let mut odd = encode_weights(
            &WeightsHeader {
                layout: LAYOUT_VERSION,
                ..WeightsHeader::default()
            },
            &[1.0],
        );
        odd.pop();
        assert!(matches!(
            decode_weights(&odd, &mut Vec::new()),
            Err(DecodeError::Length { .. })
        ));
    }
}
