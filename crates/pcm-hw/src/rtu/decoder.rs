//! A streaming Modbus RTU frame decoder: bytes in as they arrive, whole CRC-checked frames out.
//!
//! Framing by length and CRC, not by timing: the function code (and, where the length varies, the
//! byte-count field) says how long a frame is; a candidate is accepted only when its CRC matches.
//! A candidate with a wrong CRC, an unknown function or an impossible byte count costs one byte:
//! the decoder drops the first byte of its buffer and tries again (resynchronisation), so garbage
//! before a frame, a corrupted frame and a frame split across many reads are all handled, and no
//! input can make the buffer grow past [`super::MAX_ADU_LEN`] bytes plus one read.

use super::{crc, FC_READ_HOLDING, FC_READ_INPUT, FC_WRITE_MULTIPLE, FC_WRITE_SINGLE};

/// Which side of the bus the decoder listens to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Frames sent by the client (a server, e.g. the emulated device, decodes these).
    Requests,
    /// Frames sent by a server (the client decodes these).
    Responses,
}

/// What a decoder holds about a candidate at the front of its buffer.
enum Candidate {
    /// A frame of this many bytes (CRC not yet checked).
    Len(usize),
    /// Not enough bytes yet to know the length.
    NeedMore,
    /// The first byte cannot start a frame.
    Reject,
}

/// Streaming frame decoder. Feed bytes with [`FrameDecoder::push`], take frames with
/// [`FrameDecoder::next_frame`].
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    dir: Direction,
    buf: Vec<u8>,
    discarded: u64,
}

impl FrameDecoder {
    /// An empty decoder for frames travelling in `dir`.
    pub fn new(dir: Direction) -> Self {
        Self {
            dir,
            buf: Vec::with_capacity(2 * super::MAX_ADU_LEN),
            discarded: 0,
        }
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes received but not yet part of a returned frame.
    pub fn pending(&self) -> &[u8] {
        &self.buf
    }

    /// Number of bytes dropped so far while resynchronising (garbage, corrupted frames).
    pub fn discarded(&self) -> u64 {
        self.discarded
    }

    /// Drop everything buffered (e.g. stale bytes before a new request); counts as discarded.
    pub fn clear(&mut self) {
        self.discarded += self.buf.len() as u64;
        self.buf.clear();
    }

    fn candidate(&self) -> Candidate {
        let b = &self.buf;
        if b.len() < 2 {
            return Candidate::NeedMore;
        }
        // Slave ids 1..=247 on the wire (0 is broadcast, which gets no reply and which pcm never
        // sends).
        if b[0] == 0 || b[0] > 247 {
            return Candidate::Reject;
        }
        let fc = b[1];
        match self.dir {
            Direction::Responses => match fc {
                FC_READ_HOLDING | FC_READ_INPUT => match b.get(2) {
                    None => Candidate::NeedMore,
                    Some(&n) if n == 0 || n % 2 != 0 || n > 250 => Candidate::Reject,
                    Some(&n) => Candidate::Len(5 + usize::from(n)),
                },
                FC_WRITE_SINGLE | FC_WRITE_MULTIPLE => Candidate::Len(8),
                f if f & 0x80 != 0 => Candidate::Len(5),
                _ => Candidate::Reject,
            },
            Direction::Requests => match fc {
                FC_READ_HOLDING | FC_READ_INPUT | FC_WRITE_SINGLE => Candidate::Len(8),
                FC_WRITE_MULTIPLE => match b.get(6) {
                    None => Candidate::NeedMore,
                    Some(&n) if n == 0 || n % 2 != 0 || n > 246 => Candidate::Reject,
                    Some(&n) => Candidate::Len(9 + usize::from(n)),
                },
                _ => Candidate::Reject,
            },
        }
    }

    fn drop_front(&mut self, n: usize) {
        self.buf.drain(..n);
    }

    /// The next whole frame (slave id through CRC) whose CRC matches, or `None` when the buffered
    /// bytes do not (yet) hold one. Bytes that cannot start a valid frame are discarded.
    pub fn next_frame(&mut self) -> Option<Vec<u8>> {
        loop {
            match self.candidate() {
                Candidate::NeedMore => return None,
                Candidate::Reject => {
                    self.drop_front(1);
                    self.discarded += 1;
                }
                Candidate::Len(n) => {
                    if self.buf.len() < n {
                        return None;
                    }
                    if crc::crc_ok(&self.buf[..n]) {
                        let frame = self.buf[..n].to_vec();
                        self.drop_front(n);
                        return Some(frame);
                    }
                    self.drop_front(1);
                    self.discarded += 1;
                }
            }
        }
    }

    /// Give up on a partial candidate at the front (e.g. after a reply timeout): drop one byte and
    /// look for a frame in what remains. Returns a frame if one is found.
    pub fn resync(&mut self) -> Option<Vec<u8>> {
        if !self.buf.is_empty() {
            self.drop_front(1);
            self.discarded += 1;
        }
        self.next_frame()
    }
}

#[cfg(test)]
mod tests {
    use super::super::{decode_response, encode_request, encode_response, Request, Response};
    use super::*;

    fn spec_reply() -> Vec<u8> {
        vec![
            0x11, 0x03, 0x06, 0xAE, 0x41, 0x56, 0x52, 0x43, 0x40, 0x49, 0xAD,
        ]
    }

    #[test]
    fn a_frame_split_across_reads_comes_out_once_whole() {
        let wire = spec_reply();
        for split in 1..wire.len() {
            let mut d = FrameDecoder::new(Direction::Responses);
            d.push(&wire[..split]);
            assert_eq!(d.next_frame(), None, "split at {split}");
            d.push(&wire[split..]);
            assert_eq!(d.next_frame(), Some(wire.clone()), "split at {split}");
            assert_eq!(d.next_frame(), None);
        }
        // One byte per read.
        let mut d = FrameDecoder::new(Direction::Responses);
        let mut got = Vec::new();
        for b in &wire {
            d.push(&[*b]);
            got.extend(d.next_frame());
        }
        assert_eq!(got, vec![wire]);
        assert_eq!(d.discarded(), 0);
    }

    #[test]
    fn garbage_before_a_frame_is_skipped() {
        let mut d = FrameDecoder::new(Direction::Responses);
        let garbage = [0x00, 0xFF, 0x11, 0x03, 0x99, 0x11];
        d.push(&garbage);
        d.push(&spec_reply());
        assert_eq!(d.next_frame(), Some(spec_reply()));
        assert_eq!(d.discarded(), garbage.len() as u64);
    }

    #[test]
    fn a_wrong_crc_is_dropped_and_the_next_frame_found() {
        let mut bad = spec_reply();
        bad[5] ^= 0x01;
        let good = encode_response(0x11, &Response::WriteMultiple { start: 1, qty: 2 }).unwrap();
        let mut d = FrameDecoder::new(Direction::Responses);
        d.push(&bad);
        assert_eq!(d.next_frame(), None);
        d.push(&good);
        let f = d.next_frame().unwrap();
        assert_eq!(f, good);
        assert!(decode_response(&f).is_ok());
    }

    #[test]
    fn requests_of_every_function_are_framed_back_to_back() {
        let reqs = [
            Request::ReadHolding {
                start: 0x6B,
                qty: 3,
            },
            Request::ReadInput { start: 8, qty: 1 },
            Request::WriteSingle { addr: 1, value: 3 },
            Request::WriteMultiple {
                start: 1,
                values: vec![10, 258, 7],
            },
        ];
        let mut stream = Vec::new();
        for r in &reqs {
            stream.extend(encode_request(0x11, r).unwrap());
        }
        let mut d = FrameDecoder::new(Direction::Requests);
        let mut n = 0;
        for chunk in stream.chunks(5) {
            d.push(chunk);
            while let Some(f) = d.next_frame() {
                let (slave, r) = super::super::decode_request(&f).unwrap();
                assert_eq!(slave, 0x11);
                assert_eq!(r, reqs[n]);
                n += 1;
            }
        }
        assert_eq!(n, reqs.len());
    }

    #[test]
    fn resync_after_a_stuck_partial_candidate() {
        // A garbage header that announces a long read reply, then a real exception reply.
        let mut d = FrameDecoder::new(Direction::Responses);
        d.push(&[0x11, 0x03, 0xF0]);
        let exc = encode_response(
            0x11,
            &Response::Exception {
                function: 3,
                code: super::super::ExceptionCode::IllegalDataAddress,
            },
        )
        .unwrap();
        d.push(&exc);
        assert_eq!(d.next_frame(), None);
        assert_eq!(d.resync(), Some(exc));
    }

    #[test]
    fn random_bytes_never_panic_and_stay_bounded() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for dir in [Direction::Requests, Direction::Responses] {
            let mut d = FrameDecoder::new(dir);
            for _ in 0..2000 {
                let n = rng.gen_range(0..40);
                let chunk: Vec<u8> = (0..n).map(|_| rng.gen()).collect();
                d.push(&chunk);
                while let Some(f) = d.next_frame() {
                    assert!(crc::crc_ok(&f));
                }
                assert!(d.pending().len() <= super::super::MAX_ADU_LEN + 40);
            }
        }
    }

    proptest::proptest! {
        /// A valid frame after arbitrary garbage is always recovered: by `next_frame`, or by
        /// `resync` when the garbage announced a longer frame that never came.
        #[test]
        fn a_frame_after_any_garbage_is_recovered(
            garbage in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..64),
            values in proptest::collection::vec(proptest::prelude::any::<u16>(), 1..20),
            chunk in 1usize..16,
        ) {
            let frame = encode_response(0x11, &Response::ReadHolding(values)).unwrap();
            let mut stream = garbage.clone();
            stream.extend(&frame);
            let mut d = FrameDecoder::new(Direction::Responses);
            let mut got = Vec::new();
            for piece in stream.chunks(chunk) {
                d.push(piece);
                while let Some(f) = d.next_frame() {
                    got.push(f);
                }
            }
            while !d.pending().is_empty() {
                got.extend(d.resync());
            }
            proptest::prop_assert!(got.contains(&frame), "garbage {:02X?}", garbage);
        }
    }
}
