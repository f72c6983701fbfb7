//! Bounds-checked parsers for the MCAP record bodies the reader needs.
//!
//! Why not `mcap::parse_record`: its string fields are read by binrw, which reserves the
//! declared length before reading, so a corrupt 32-bit string length makes it allocate up to
//! 4 GiB (found by the cargo-fuzz target `read_log`; and it can slice out of range on a bogus
//! attachment length). Every length here is checked against the bytes actually present first,
//! so memory use is bounded by the input.
//!
//! Layouts (MCAP spec, little-endian): strings are `u32 length + UTF-8`, byte arrays
//! `u32 length + bytes` (schema data) or `u64 length + bytes` (chunk records), string maps
//! `u32 byte length + (string, string)*`.

use std::collections::BTreeMap;

/// A bounds-checked little-endian reader over one record body.
#[derive(Debug)]
pub(crate) struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    pub(crate) fn new(data: &'a [u8]) -> Self {
        Cursor { data, pos: 0 }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let left = self.data.len() - self.pos;
        if n > left {
            return Err(format!(
                "{what} needs {n} bytes at body offset {}, only {left} left",
                self.pos
            ));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], String> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N, what)?);
        Ok(out)
    }

    pub(crate) fn u16(&mut self, what: &str) -> Result<u16, String> {
        self.array(what).map(u16::from_le_bytes)
    }

    pub(crate) fn u32(&mut self, what: &str) -> Result<u32, String> {
        self.array(what).map(u32::from_le_bytes)
    }

    pub(crate) fn u64(&mut self, what: &str) -> Result<u64, String> {
        self.array(what).map(u64::from_le_bytes)
    }

    /// A length that must fit in what is left.
    fn len(&mut self, declared: u64, what: &str) -> Result<usize, String> {
        let left = (self.data.len() - self.pos) as u64;
        if declared > left {
            return Err(format!(
                "{what} declares {declared} bytes at body offset {}, only {left} left",
                self.pos
            ));
        }
        // declared <= left <= usize::MAX.
        Ok(declared as usize)
    }

    pub(crate) fn string(&mut self, what: &str) -> Result<String, String> {
        let n = self.u32(what)?;
        let n = self.len(u64::from(n), what)?;
        let bytes = self.take(n, what)?;
        String::from_utf8(bytes.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }

    pub(crate) fn bytes_u32(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.u32(what)?;
        let n = self.len(u64::from(n), what)?;
        self.take(n, what)
    }

    pub(crate) fn bytes_u64(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.u64(what)?;
        let n = self.len(n, what)?;
        self.take(n, what)
    }

    pub(crate) fn string_map(&mut self, what: &str) -> Result<BTreeMap<String, String>, String> {
        let n = self.u32(what)?;
        let n = self.len(u64::from(n), what)?;
        let mut inner = Cursor::new(self.take(n, what)?);
        let mut out = BTreeMap::new();
        while inner.pos < inner.data.len() {
            let k = inner.string(what)?;
            let v = inner.string(what)?;
            if out.insert(k.clone(), v).is_some() {
                return Err(format!("{what} has the key {k:?} twice"));
            }
        }
        Ok(out)
    }

    pub(crate) fn rest(&mut self) -> &'a [u8] {
        let s = &self.data[self.pos..];
        self.pos = self.data.len();
        s
    }
}

/// Header record (opcode 0x01).
#[derive(Debug)]
pub(crate) struct Header {
    pub profile: String,
    pub library: String,
}

pub(crate) fn header(body: &[u8]) -> Result<Header, String> {
    let mut c = Cursor::new(body);
    Ok(Header {
        profile: c.string("header profile")?,
        library: c.string("header library")?,
    })
}

/// Footer record (opcode 0x02).
#[derive(Debug)]
pub(crate) struct Footer {
    pub summary_start: u64,
    pub summary_crc: u32,
}

pub(crate) fn footer(body: &[u8]) -> Result<Footer, String> {
    let mut c = Cursor::new(body);
    let summary_start = c.u64("footer summary_start")?;
    let _summary_offset_start = c.u64("footer summary_offset_start")?;
    let summary_crc = c.u32("footer summary_crc")?;
    Ok(Footer {
        summary_start,
        summary_crc,
    })
}

/// Schema record (opcode 0x03).
#[derive(Debug)]
pub(crate) struct Schema {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

pub(crate) fn schema(body: &[u8]) -> Result<Schema, String> {
    let mut c = Cursor::new(body);
    Ok(Schema {
        id: c.u16("schema id")?,
        name: c.string("schema name")?,
        encoding: c.string("schema encoding")?,
        data: c.bytes_u32("schema data")?.to_vec(),
    })
}

/// Channel record (opcode 0x04).
#[derive(Debug)]
pub(crate) struct Channel {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
}

pub(crate) fn channel(body: &[u8]) -> Result<Channel, String> {
    let mut c = Cursor::new(body);
    let ch = Channel {
        id: c.u16("channel id")?,
        schema_id: c.u16("channel schema_id")?,
        topic: c.string("channel topic")?,
        message_encoding: c.string("channel message_encoding")?,
    };
    let _metadata = c.string_map("channel metadata")?;
    Ok(ch)
}

/// Message record (opcode 0x05), borrowing its data.
#[derive(Debug)]
pub(crate) struct Message<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

pub(crate) fn message(body: &[u8]) -> Result<Message<'_>, String> {
    let mut c = Cursor::new(body);
    Ok(Message {
        channel_id: c.u16("message channel_id")?,
        sequence: c.u32("message sequence")?,
        log_time: c.u64("message log_time")?,
        publish_time: c.u64("message publish_time")?,
        data: c.rest(),
    })
}

/// Chunk record (opcode 0x06), borrowing its compressed records.
#[derive(Debug)]
pub(crate) struct Chunk<'a> {
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: String,
    pub records: &'a [u8],
}

pub(crate) fn chunk(body: &[u8]) -> Result<Chunk<'_>, String> {
    let mut c = Cursor::new(body);
    let _start = c.u64("chunk message_start_time")?;
    let _end = c.u64("chunk message_end_time")?;
    Ok(Chunk {
        uncompressed_size: c.u64("chunk uncompressed_size")?,
        uncompressed_crc: c.u32("chunk uncompressed_crc")?,
        compression: c.string("chunk compression")?,
        records: c.bytes_u64("chunk records")?,
    })
}

/// Metadata record (opcode 0x0C).
pub(crate) fn metadata(body: &[u8]) -> Result<(String, BTreeMap<String, String>), String> {
    let mut c = Cursor::new(body);
    let name = c.string("metadata name")?;
    let map = c.string_map("metadata")?;
    Ok((name, map))
}

/// The message count of a statistics record (opcode 0x0B; its first field).
pub(crate) fn statistics_message_count(body: &[u8]) -> Result<u64, String> {
    Cursor::new(body).u64("statistics message_count")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s.as_bytes());
        v
    }

    #[test]
    fn parses_a_channel_with_metadata() {
        let mut body = vec![7, 0, 2, 0];
        body.extend(string("/pcm/x"));
        body.extend(string("json"));
        let mut map = string("k");
        map.extend(string("v"));
        body.extend((map.len() as u32).to_le_bytes());
        body.extend(map);
        let ch = channel(&body).unwrap();
        assert_eq!((ch.id, ch.schema_id), (7, 2));
        assert_eq!(ch.topic, "/pcm/x");
        assert_eq!(ch.message_encoding, "json");
    }

    #[test]
    fn huge_declared_lengths_are_refused_without_allocating() {
        // A string claiming 4 GiB in a 10-byte body.
        let body = [0xff, 0xff, 0xff, 0xff, b'a', b'b', 0, 0, 0, 0];
        let e = header(&body).unwrap_err();
        assert!(e.contains("declares 4294967295 bytes"), "{e}");
        let mut chunk_body = vec![0u8; 28];
        chunk_body.extend(string("zstd"));
        chunk_body.extend(u64::MAX.to_le_bytes());
        let e = chunk(&chunk_body).unwrap_err();
        assert!(e.contains("chunk records declares"), "{e}");
        assert!(message(&[1, 2, 3]).is_err());
        let mut dup = string("k");
        dup.extend(string("v"));
        dup.extend(string("k"));
        dup.extend(string("w"));
        let mut m = string("pcm");
        m.extend((dup.len() as u32).to_le_bytes());
        m.extend(dup);
        assert!(metadata(&m).unwrap_err().contains("twice"));
    }
}
