//! TensorBoard event files (`events.out.tfevents.*`): scalars only, written by hand.
//!
//! A file is a sequence of TFRecords (length, masked CRC-32C of the length, an `Event`
//! protocol buffer, its masked CRC-32C). An event carries its wall time, the step and a
//! `Summary` of `(tag, simple_value)` pairs; the first one names the file version.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Writes scalar summaries to one event file.
pub struct EventWriter {
    file: BufWriter<File>,
    path: PathBuf,
}

/// CRC-32C (Castagnoli), bit by bit: a few hundred bytes per update.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82f6_3b78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field.
fn bytes_field(field: u32, data: &[u8], out: &mut Vec<u8>) {
    varint(((field << 3) | 2) as u64, out);
    varint(data.len() as u64, out);
    out.extend_from_slice(data);
}

fn wall_time() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl EventWriter {
    /// A new event file in `dir` (created if missing).
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "forage".into());
        let path = dir.join(format!(
            "events.out.tfevents.{}.{host}.{}",
            wall_time() as u64,
            std::process::id()
        ));
        let mut w = EventWriter {
            file: BufWriter::new(File::create(&path)?),
            path,
        };
        let mut event = Vec::new();
        event.push(0x09); // wall_time, fixed64
        event.extend_from_slice(&wall_time().to_le_bytes());
        bytes_field(3, b"brain.Event:2", &mut event);
        w.record(&event)?;
        w.file.flush()?;
        Ok(w)
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.file.write_all(&len)?;
        self.file.write_all(&masked_crc(&len).to_le_bytes())?;
        self.file.write_all(data)?;
        self.file.write_all(&masked_crc(data).to_le_bytes())
    }

    /// One event at `step` holding every `(tag, value)` of `scalars` (non-finite values are
    /// left out), flushed.
    pub fn scalars(&mut self, step: u64, scalars: &[(&str, f64)]) -> std::io::Result<()> {
        let mut summary = Vec::new();
        for &(tag, value) in scalars.iter().filter(|s| s.1.is_finite()) {
            let mut v = Vec::new();
            bytes_field(1, tag.as_bytes(), &mut v);
            v.push(0x15); // simple_value, fixed32
            v.extend_from_slice(&(value as f32).to_le_bytes());
            bytes_field(1, &v, &mut summary);
        }
        let mut event = Vec::new();
        event.push(0x09);
        event.extend_from_slice(&wall_time().to_le_bytes());
        event.push(0x10); // step, varint
        varint(step, &mut event);
        bytes_field(5, &summary, &mut event);
        self.record(&event)?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
    }

    #[test]
    fn records_frame_their_events_with_checked_lengths() {
        let dir = std::env::temp_dir().join(format!("forage-tb-{}", std::process::id()));
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(7, &[("loss", 0.5), ("skipped", f64::NAN)])
            .unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let mut at = 0;
        let mut events = Vec::new();
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            let len_crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap());
            assert_eq!(len_crc, masked_crc(&bytes[at..at + 8]));
            let data = &bytes[at + 12..at + 12 + len];
            let crc = u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap());
            assert_eq!(crc, masked_crc(data));
            events.push(data.to_vec());
            at += 16 + len;
        }
        assert_eq!(events.len(), 2);
        let second = &events[1];
        assert_eq!(&second[9..11], &[0x10, 7]); // step 7 after the wall time
        assert!(second.windows(4).any(|w| w == b"loss"));
        assert!(!second.windows(7).any(|w| w == b"skipped"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
