//! The streaming frame decoder: feed it any byte chunks as they arrive from the serial
//! line; it hands out every intact frame, resynchronizes on the next 0x00 after garbage,
//! and counts what went wrong. Fixed storage, total over all inputs (never panics).

use super::cobs;
use super::frame::{Frame, PacketError, PACKET_LEN};

/// Longest COBS run between delimiters that can hold a frame.
const MAX_RUN: usize = cobs::max_encoded_len(PACKET_LEN);

/// Counters of the link's health since the decoder was created (64-bit: a serial link
/// cannot overflow them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Bytes fed to the decoder.
    pub bytes: u64,
    /// Intact frames handed out.
    pub frames: u64,
    /// Runs between delimiters with a frame's shape but a wrong CRC.
    pub crc_errors: u64,
    /// Runs that are not a frame for another reason (COBS error, wrong length, too long,
    /// unknown version, invalid fields).
    pub malformed: u64,
    /// Times the decoder threw away a run of bytes to find the next frame (every CRC
    /// error or malformed run is one resync).
    pub resyncs: u64,
    /// Bytes thrown away in those runs.
    pub bytes_discarded: u64,
    /// Frames missing according to gaps in the sequence numbers.
    pub dropped_frames: u64,
    /// Frames whose sequence number went backwards (a firmware restart or reordering).
    pub seq_resets: u64,
    /// Frames with the same sequence number as the one before (sent twice).
    pub duplicate_frames: u64,
    /// Frames with a version this decoder does not read (also counted as malformed).
    pub unsupported_version: u64,
}

/// Streaming decoder of COBS-framed tracker frames.
#[derive(Debug, Clone)]
pub struct Decoder {
    run: [u8; MAX_RUN],
    len: usize,
    /// The current run outgrew [`MAX_RUN`]: skip to the next delimiter.
    overflowed: bool,
    last_seq: Option<u32>,
    counters: LinkCounters,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// A decoder that has seen nothing yet.
    pub const fn new() -> Self {
        Decoder {
            run: [0; MAX_RUN],
            len: 0,
            overflowed: false,
            last_seq: None,
            counters: LinkCounters {
                bytes: 0,
                frames: 0,
                crc_errors: 0,
                malformed: 0,
                resyncs: 0,
                bytes_discarded: 0,
                dropped_frames: 0,
                seq_resets: 0,
                duplicate_frames: 0,
                unsupported_version: 0,
            },
        }
    }

    /// The link counters so far.
    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    /// Feeds one byte; returns a frame when this byte completed an intact one.
    pub fn push_byte(&mut self, b: u8) -> Option<Frame> {
        self.counters.bytes += 1;
        if b != 0 {
            if self.len < MAX_RUN {
                self.run[self.len] = b;
                self.len += 1;
            } else {
                self.overflowed = true;
                self.counters.bytes_discarded += 1;
            }
            return None;
        }
        // Delimiter: close the run.
        let len = core::mem::replace(&mut self.len, 0);
        if core::mem::replace(&mut self.overflowed, false) {
            self.discard(len, false);
            return None;
        }
        if len == 0 {
            return None; // back-to-back delimiters: the idle / sync pattern
        }
        let mut packet = [0u8; PACKET_LEN + 1];
        let frame = match cobs::decode(&self.run[..len], &mut packet) {
            Ok(n) => Frame::from_packet(&packet[..n]),
            Err(_) => Err(PacketError::Length),
        };
        match frame {
            Ok(frame) => {
                self.note_seq(frame.seq);
                self.counters.frames += 1;
                Some(frame)
            }
            Err(err) => {
                match err {
                    PacketError::Crc => self.counters.crc_errors += 1,
                    PacketError::Version(_) => {
                        self.counters.unsupported_version += 1;
                        self.counters.malformed += 1;
                    }
                    PacketError::Length | PacketError::Invalid => self.counters.malformed += 1,
                }
                self.discard(len, true);
                None
            }
        }
    }

    /// Feeds a chunk of bytes, calling `on_frame` for every intact frame in order.
    pub fn push(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Frame)) {
        for &b in bytes {
            if let Some(f) = self.push_byte(b) {
                on_frame(f);
            }
        }
    }

    fn discard(&mut self, kept_len: usize, classified: bool) {
        if !classified {
            self.counters.malformed += 1;
        }
        self.counters.resyncs += 1;
        self.counters.bytes_discarded += kept_len as u64;
    }

    fn note_seq(&mut self, seq: u32) {
        if let Some(last) = self.last_seq {
            let gap = seq.wrapping_sub(last).wrapping_sub(1);
            if seq == last {
                self.counters.duplicate_frames += 1;
            } else if gap < 1 << 31 {
                self.counters.dropped_frames += gap as u64;
            } else {
                self.counters.seq_resets += 1;
            }
        }
        self.last_seq = Some(seq);
    }
}
