//! A reader for ROS1 bag files, format 2.0, as librealsense writes them.
//!
//! A bag is the line `#ROSBAG V2.0\n` followed by records. A record is a little-endian `u32`
//! header length, the header (fields, each a `u32` length and `name=value` bytes), a `u32`
//! data length and the data. The header field `op` says what the record is: bag header (3),
//! chunk (5), connection (7), message data (2), index data (4) or chunk info (6). Chunks hold
//! the connection and message records, stored as is (`compression=none`) or as an LZ4 *frame*
//! (`compression=lz4`); bz2 is refused with a clear error.
//!
//! [`BagReader::open`] reads the whole file once, record by record (it does not need the index
//! at the end, so a bag whose recording was cut off still reads up to its last whole record),
//! and lets the caller look at every message; [`BagReader::message`] reads one message again
//! later, keeping the last two chunks decompressed. Every error names the file and the record's
//! byte offset.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::{format_error, io_error};
use crate::CameraError;

/// The first line of a bag file, format 2.0.
pub const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

const OP_MESSAGE_DATA: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_INDEX_DATA: u8 = 0x04;
const OP_CHUNK: u8 = 0x05;
const OP_CHUNK_INFO: u8 = 0x06;
const OP_CONNECTION: u8 = 0x07;

/// The largest record header accepted (real headers are a few hundred bytes).
const MAX_HEADER_LEN: u32 = 1 << 20;
/// The largest uncompressed chunk accepted (librealsense writes chunks of a few MiB).
const MAX_CHUNK_LEN: u32 = 1 << 30;

/// A ROS time (`u32` seconds, `u32` nanoseconds) as a duration since the epoch of its clock.
pub fn ros_time(sec: u32, nsec: u32) -> Duration {
    Duration::from_secs(u64::from(sec)) + Duration::from_nanos(u64::from(nsec))
}

/// A topic of the bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Connection {
    /// The connection id used by message records.
    pub id: u32,
    /// The topic name.
    pub topic: String,
    /// The message type (`sensor_msgs/Image`...).
    pub msg_type: String,
}

/// Where one message record's data lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageRef {
    /// The connection id.
    pub conn: u32,
    /// The record time (when the recorder wrote it).
    pub time: Duration,
    /// The chunk, an index into the reader's chunk list.
    pub chunk: usize,
    /// Byte offset of the message data in the decompressed chunk.
    pub offset: usize,
    /// Length of the message data in bytes.
    pub len: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Compression {
    None,
    Lz4,
}

/// Where one chunk lies in the file.
#[derive(Debug, Clone, Copy)]
struct ChunkRef {
    record_offset: u64,
    data_offset: u64,
    data_len: u32,
    compression: Compression,
    uncompressed_len: u32,
}

/// The fields of one record header.
#[derive(Debug)]
struct Header<'a> {
    fields: Vec<(&'a [u8], &'a [u8])>,
}

impl<'a> Header<'a> {
    fn parse(bytes: &'a [u8]) -> Result<Self, String> {
        let mut fields = Vec::new();
        let mut pos = 0usize;
        while pos < bytes.len() {
            let len_bytes = bytes
                .get(pos..pos + 4)
                .ok_or_else(|| format!("header field length at header byte {pos} is cut off"))?;
            let len = u32::from_le_bytes([len_bytes[0], len_bytes[1], len_bytes[2], len_bytes[3]]) as usize;
            pos += 4;
            let field = bytes.get(pos..pos + len).ok_or_else(|| {
                format!("header field at header byte {pos} says {len} bytes, past the header's end")
            })?;
            pos += len;
            let eq = field
                .iter()
                .position(|&b| b == b'=')
                .ok_or_else(|| format!("header field {:?} has no '='", String::from_utf8_lossy(field)))?;
            fields.push((&field[..eq], &field[eq + 1..]));
        }
        Ok(Self { fields })
    }

    fn get(&self, name: &str) -> Result<&'a [u8], String> {
        self.fields
            .iter()
            .find(|(n, _)| *n == name.as_bytes())
            .map(|(_, v)| *v)
            .ok_or_else(|| format!("header field '{name}' missing"))
    }

    fn op(&self) -> Result<u8, String> {
        match self.get("op")? {
            [op] => Ok(*op),
            v => Err(format!("header field 'op' has {} bytes, expected 1", v.len())),
        }
    }

    fn u32(&self, name: &str) -> Result<u32, String> {
        let v = self.get(name)?;
        let b: [u8; 4] = v
            .try_into()
            .map_err(|_| format!("header field '{name}' has {} bytes, expected 4", v.len()))?;
        Ok(u32::from_le_bytes(b))
    }

    fn time(&self, name: &str) -> Result<Duration, String> {
        let v = self.get(name)?;
        let b: [u8; 8] = v
            .try_into()
            .map_err(|_| format!("header field '{name}' has {} bytes, expected 8", v.len()))?;
        let sec = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let nsec = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
        if nsec >= 1_000_000_000 {
            return Err(format!("header field '{name}' has {nsec} nanoseconds"));
        }
        Ok(ros_time(sec, nsec))
    }

    fn string(&self, name: &str) -> Result<String, String> {
        let v = self.get(name)?;
        String::from_utf8(v.to_vec()).map_err(|_| format!("header field '{name}' is not UTF-8"))
    }
}

/// An open bag: its connections and the places of its messages.
#[derive(Debug)]
pub struct BagReader {
    path: PathBuf,
    file: BufReader<File>,
    connections: BTreeMap<u32, Connection>,
    chunks: Vec<ChunkRef>,
    messages: Vec<MessageRef>,
    // The last two chunks decompressed, newest last.
    cache: Vec<(usize, Vec<u8>)>,
}

fn le_u32(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

impl BagReader {
    /// Opens and reads the bag at `path`, calling `visit` with every message (its connection,
    /// where it lies, and its data) in file order. An error from `visit` stops the reading.
    pub fn open(
        path: &Path,
        mut visit: impl FnMut(&Connection, &MessageRef, &[u8]) -> Result<(), CameraError>,
    ) -> Result<Self, CameraError> {
        let file = File::open(path).map_err(|e| io_error(path, e))?;
        let file_len = file.metadata().map_err(|e| io_error(path, e))?.len();
        let mut file = BufReader::new(file);
        let mut magic = [0u8; MAGIC.len()];
        if file_len < MAGIC.len() as u64 {
            return Err(format_error(
                path,
                format!("{file_len} bytes: too short for a ROS bag"),
            ));
        }
        file.read_exact(&mut magic).map_err(|e| io_error(path, e))?;
        if magic != MAGIC {
            return Err(format_error(
                path,
                format!(
                    "not a ROS bag v2.0: file starts with {:?}, expected {:?}",
                    String::from_utf8_lossy(&magic),
                    String::from_utf8_lossy(MAGIC)
                ),
            ));
        }
        let mut reader = Self {
            path: path.to_path_buf(),
            file,
            connections: BTreeMap::new(),
            chunks: Vec::new(),
            messages: Vec::new(),
            cache: Vec::new(),
        };
        let mut pos = MAGIC.len() as u64;
        let mut saw_bag_header = false;
        while pos < file_len {
            let record_at = pos;
            let err = |what: String| format_error(path, format!("record at byte {record_at}: {what}"));
            let header_bytes = reader.read_block(&mut pos, file_len, MAX_HEADER_LEN, "header")?;
            let header = Header::parse(&header_bytes).map_err(err)?;
            let op = header.op().map_err(err)?;
            let data_len = reader.read_len(&mut pos, file_len, "data")?;
            match op {
                OP_BAG_HEADER => {
                    saw_bag_header = true;
                    let index_pos = header.get("index_pos").map_err(err)?;
                    if index_pos.iter().all(|&b| b == 0) {
                        tracing::warn!(path = %path.display(), "bag was not closed (no index): reading records up to its end");
                    }
                    reader.skip(&mut pos, data_len)?;
                }
                OP_CHUNK => {
                    if !saw_bag_header {
                        return Err(err("chunk before the bag header record".into()));
                    }
                    let compression = match header.get("compression").map_err(err)? {
                        b"none" => Compression::None,
                        b"lz4" => Compression::Lz4,
                        b"bz2" => {
                            return Err(err("chunk compression bz2 is not supported (lz4 or none)".into()));
                        }
                        other => {
                            return Err(err(format!(
                                "unknown chunk compression {:?}",
                                String::from_utf8_lossy(other)
                            )));
                        }
                    };
                    let uncompressed_len = header.u32("size").map_err(err)?;
                    if uncompressed_len > MAX_CHUNK_LEN {
                        return Err(err(format!(
                            "chunk size {uncompressed_len} is over {MAX_CHUNK_LEN} bytes"
                        )));
                    }
                    let chunk = ChunkRef {
                        record_offset: record_at,
                        data_offset: pos,
                        data_len,
                        compression,
                        uncompressed_len,
                    };
                    let data = reader.read_exact_at(&mut pos, data_len)?;
                    let raw = decompress(&data, &chunk).map_err(err)?;
                    let index = reader.chunks.len();
                    reader.chunks.push(chunk);
                    reader.scan_chunk(index, &raw, &mut visit)?;
                }
                OP_CONNECTION => {
                    let data = reader.read_exact_at(&mut pos, data_len)?;
                    let conn = connection(&header, &data).map_err(err)?;
                    reader.connections.entry(conn.id).or_insert(conn);
                }
                OP_INDEX_DATA | OP_CHUNK_INFO => reader.skip(&mut pos, data_len)?,
                OP_MESSAGE_DATA => {
                    return Err(err("message data record outside a chunk".into()));
                }
                other => {
                    tracing::debug!(op = other, record_at, "skipping unknown bag record");
                    reader.skip(&mut pos, data_len)?;
                }
            }
        }
        if !saw_bag_header {
            return Err(format_error(path, "no bag header record"));
        }
        Ok(reader)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// All connections (topics), by id.
    pub fn connections(&self) -> &BTreeMap<u32, Connection> {
        &self.connections
    }

    /// All messages, in file order.
    pub fn messages(&self) -> &[MessageRef] {
        &self.messages
    }

    /// The data of one message (borrowed from the chunk cache).
    pub fn message(&mut self, m: &MessageRef) -> Result<&[u8], CameraError> {
        let fits = self.chunks.get(m.chunk).is_some_and(|c| {
            m.offset
                .checked_add(m.len)
                .is_some_and(|end| end <= c.uncompressed_len as usize)
        });
        if !fits {
            return Err(format_error(
                &self.path,
                format!(
                    "message at chunk {} byte {} ({} bytes) is not inside a chunk",
                    m.chunk, m.offset, m.len
                ),
            ));
        }
        let chunk = self.chunk(m.chunk)?;
        Ok(&chunk[m.offset..m.offset + m.len])
    }

    fn chunk(&mut self, index: usize) -> Result<&[u8], CameraError> {
        if let Some(pos) = self.cache.iter().position(|(i, _)| *i == index) {
            let entry = self.cache.remove(pos);
            self.cache.push(entry);
        } else {
            let chunk = *self
                .chunks
                .get(index)
                .ok_or_else(|| format_error(&self.path, format!("no chunk {index}")))?;
            let mut pos = chunk.data_offset;
            self.file
                .seek(SeekFrom::Start(pos))
                .map_err(|e| io_error(&self.path, e))?;
            let data = self.read_exact_at(&mut pos, chunk.data_len)?;
            let raw = decompress(&data, &chunk).map_err(|what| {
                format_error(
                    &self.path,
                    format!("record at byte {}: {what}", chunk.record_offset),
                )
            })?;
            if self.cache.len() == 2 {
                self.cache.remove(0);
            }
            self.cache.push((index, raw));
        }
        Ok(self.cache.last().map(|(_, d)| d.as_slice()).unwrap_or(&[]))
    }

    fn scan_chunk(
        &mut self,
        index: usize,
        raw: &[u8],
        visit: &mut impl FnMut(&Connection, &MessageRef, &[u8]) -> Result<(), CameraError>,
    ) -> Result<(), CameraError> {
        let chunk_at = self.chunks[index].record_offset;
        let path = self.path.clone();
        let mut pos = 0usize;
        while pos < raw.len() {
            let record_at = pos;
            let err = |what: String| {
                format_error(
                    &path,
                    format!(
                        "chunk record at byte {chunk_at}, inner record at chunk byte {record_at}: {what}"
                    ),
                )
            };
            let header_len = raw
                .get(pos..pos + 4)
                .map(le_u32)
                .ok_or_else(|| err("header length is cut off".into()))? as usize;
            pos += 4;
            let header_bytes = raw
                .get(pos..pos + header_len)
                .ok_or_else(|| err(format!("header of {header_len} bytes runs past the chunk")))?;
            pos += header_len;
            let header = Header::parse(header_bytes).map_err(err)?;
            let data_len = raw
                .get(pos..pos + 4)
                .map(le_u32)
                .ok_or_else(|| err("data length is cut off".into()))? as usize;
            pos += 4;
            let data = raw
                .get(pos..pos + data_len)
                .ok_or_else(|| err(format!("data of {data_len} bytes runs past the chunk")))?;
            let data_at = pos;
            pos += data_len;
            match header.op().map_err(err)? {
                OP_CONNECTION => {
                    let conn = connection(&header, data).map_err(err)?;
                    self.connections.entry(conn.id).or_insert(conn);
                }
                OP_MESSAGE_DATA => {
                    let conn_id = header.u32("conn").map_err(err)?;
                    let time = header.time("time").map_err(err)?;
                    let conn = self
                        .connections
                        .get(&conn_id)
                        .ok_or_else(|| {
                            err(format!("message for connection {conn_id}, which is not defined"))
                        })?
                        .clone();
                    let m = MessageRef {
                        conn: conn_id,
                        time,
                        chunk: index,
                        offset: data_at,
                        len: data_len,
                    };
                    visit(&conn, &m, data)?;
                    self.messages.push(m);
                }
                other => {
                    tracing::debug!(op = other, record_at, "skipping unknown record in chunk");
                }
            }
        }
        Ok(())
    }

    /// Reads a `u32` length at `pos` and checks that that many bytes follow in the file.
    fn read_len(&mut self, pos: &mut u64, file_len: u64, what: &str) -> Result<u32, CameraError> {
        if *pos + 4 > file_len {
            return Err(format_error(
                &self.path,
                format!("truncated: {what} length at byte {pos} is cut off (file is {file_len} bytes)"),
            ));
        }
        let mut b = [0u8; 4];
        self.file
            .read_exact(&mut b)
            .map_err(|e| io_error(&self.path, e))?;
        *pos += 4;
        let len = u32::from_le_bytes(b);
        if *pos + u64::from(len) > file_len {
            return Err(format_error(
                &self.path,
                format!(
                    "truncated: {what} of {len} bytes at byte {pos} runs past the end of the file ({file_len} bytes)"
                ),
            ));
        }
        Ok(len)
    }

    fn read_block(
        &mut self,
        pos: &mut u64,
        file_len: u64,
        max: u32,
        what: &str,
    ) -> Result<Vec<u8>, CameraError> {
        let at = *pos;
        let len = self.read_len(pos, file_len, what)?;
        if len > max {
            return Err(format_error(
                &self.path,
                format!("record at byte {at}: {what} of {len} bytes is over the limit of {max}"),
            ));
        }
        self.read_exact_at(pos, len)
    }

    fn read_exact_at(&mut self, pos: &mut u64, len: u32) -> Result<Vec<u8>, CameraError> {
        let mut buf = vec![0u8; len as usize];
        self.file
            .read_exact(&mut buf)
            .map_err(|e| io_error(&self.path, e))?;
        *pos += u64::from(len);
        Ok(buf)
    }

    fn skip(&mut self, pos: &mut u64, len: u32) -> Result<(), CameraError> {
        self.file
            .seek_relative(i64::from(len))
            .map_err(|e| io_error(&self.path, e))?;
        *pos += u64::from(len);
        Ok(())
    }
}

fn connection(header: &Header<'_>, data: &[u8]) -> Result<Connection, String> {
    let id = header.u32("conn")?;
    let topic = header.string("topic")?;
    let fields = Header::parse(data).map_err(|e| format!("connection {id} ({topic}) data: {e}"))?;
    let msg_type = fields
        .string("type")
        .map_err(|e| format!("connection {id} ({topic}) data: {e}"))?;
    Ok(Connection { id, topic, msg_type })
}

fn decompress(data: &[u8], chunk: &ChunkRef) -> Result<Vec<u8>, String> {
    let expected = chunk.uncompressed_len as usize;
    let raw = match chunk.compression {
        Compression::None => data.to_vec(),
        Compression::Lz4 => {
            let mut out = Vec::with_capacity(expected);
            let decoder = lz4_flex::frame::FrameDecoder::new(data);
            decoder
                .take(expected as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| format!("chunk lz4 data is corrupt: {e}"))?;
            out
        }
    };
    if raw.len() != expected {
        return Err(format!(
            "chunk holds {} bytes once decompressed, its header says {expected}",
            raw.len()
        ));
    }
    Ok(raw)
}
