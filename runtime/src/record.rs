//! Recording runs to [MCAP](https://mcap.dev) files, and reading them back.
//!
//! Every message is one of the contract's `#[repr(C)]` messages
//! ([`crate::ipc::Message`]) stored as its exact bytes (little-endian, the
//! layout of `runtime/README.md`), so a replay sees bit-identical values.
//! One schema per message type (name: the iceoryx2 type name, encoding
//! [`SCHEMA_ENCODING`], data: the layout text), one channel per service
//! (topic: the service name, message encoding [`MESSAGE_ENCODING`]); log
//! time and publish time are the cell clock in ns. Foxglove opens such a
//! file (topics, counts, timing) but has no decoder for this encoding.
//!
//! Chunks are compressed with zstd by default ([`Compression`]; a reader
//! needs zstd support, as Foxglove and the `mcap` CLI and libraries have),
//! single-threaded in the writing thread.
//!
//! [`Recorder`] writes directly (for a simulation on an injected clock);
//! [`BackgroundRecorder`] hands messages to a writer thread through a
//! bounded queue and never blocks (for a fixed-rate loop: a full queue
//! drops the message and counts it).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use hotcell_hal::ErrorKind;

use crate::ipc::{IpcError, Message};

/// The schema encoding of every schema: the layout text of `runtime/README.md`.
pub const SCHEMA_ENCODING: &str = "hotcell/c-layout";
/// The message encoding of every channel: the `#[repr(C)]` bytes.
pub const MESSAGE_ENCODING: &str = "hotcell/repr-c";

/// A recording failure.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// The file could not be created, read or written.
    #[error("recording file `{path}`")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer or reader failed.
    #[error("MCAP data of `{what}`")]
    Mcap {
        /// The file or topic.
        what: String,
        /// Why.
        #[source]
        source: mcap::McapError,
    },
    /// A recorded message is not the type asked for.
    #[error("message on `{topic}` is a `{found}`, not a `{expected}`")]
    Type {
        /// The topic.
        topic: String,
        /// Its schema name.
        found: String,
        /// The type asked for.
        expected: &'static str,
    },
    /// A recorded message has the wrong length or breaks the contract.
    #[error("message on `{topic}` does not decode")]
    Decode {
        /// The topic.
        topic: String,
        /// Why.
        #[source]
        source: IpcError,
    },
    /// A recorded message has the wrong length.
    #[error("message on `{topic}` is {len} bytes, not {expected}")]
    Length {
        /// The topic.
        topic: String,
        /// Its length.
        len: usize,
        /// The type's size.
        expected: usize,
    },
    /// The writer thread is gone (it failed or panicked).
    #[error("the recording thread stopped")]
    ThreadGone,
}

impl hotcell_hal::Error for RecordError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Io { .. } | Self::ThreadGone => ErrorKind::Other,
            Self::Mcap { .. } | Self::Type { .. } | Self::Length { .. } => ErrorKind::InvalidData,
            Self::Decode { source, .. } => hotcell_hal::Error::kind(source),
        }
    }
}

fn mcap_err(what: &str) -> impl FnOnce(mcap::McapError) -> RecordError + '_ {
    move |source| RecordError::Mcap {
        what: what.to_owned(),
        source,
    }
}

/// A schema of messages that are not the contract's [`Message`]s.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schema {
    /// The schema's name (the message type).
    pub name: &'static str,
    /// The schema's encoding.
    pub encoding: &'static str,
    /// The schema's data: the layout text.
    pub layout: &'static str,
    /// The channels' message encoding.
    pub message_encoding: &'static str,
}

/// Writes a recording.
pub struct Recorder<W: Write + Seek = BufWriter<File>> {
    writer: mcap::Writer<W>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    what: String,
}

impl<W: Write + Seek> core::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Recorder")
            .field("what", &self.what)
            .field("channels", &self.channels.len())
            .finish_non_exhaustive()
    }
}

/// How a recording's chunks are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Uncompressed chunks.
    None,
    /// zstd at its default level (the default).
    #[default]
    Zstd,
}

impl Compression {
    /// The name of the compression (`none`, `zstd`).
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Zstd => "zstd",
        }
    }

    const fn mcap(self) -> Option<mcap::Compression> {
        match self {
            Self::None => None,
            Self::Zstd => Some(mcap::Compression::Zstd),
        }
    }
}

impl core::fmt::Display for Compression {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

impl core::str::FromStr for Compression {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "zstd" => Ok(Self::Zstd),
            _ => Err(format!("`{s}` is not a compression (none, zstd)")),
        }
    }
}

impl Recorder {
    /// A recording into a new file at `path` (truncated if it exists),
    /// zstd-compressed.
    ///
    /// # Errors
    /// [`RecordError::Io`], [`RecordError::Mcap`].
    pub fn create(path: impl AsRef<Path>) -> Result<Self, RecordError> {
        Self::create_with(path, Compression::default())
    }

    /// As [`Self::create`], compressed with `compression`.
    ///
    /// # Errors
    /// [`RecordError::Io`], [`RecordError::Mcap`].
    pub fn create_with(
        path: impl AsRef<Path>,
        compression: Compression,
    ) -> Result<Self, RecordError> {
        let path = path.as_ref();
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::with_compression(
            BufWriter::new(file),
            &path.display().to_string(),
            compression,
        )
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// A recording into `sink`, `what` naming it in errors,
    /// zstd-compressed.
    ///
    /// # Errors
    /// [`RecordError::Mcap`].
    pub fn new(sink: W, what: &str) -> Result<Self, RecordError> {
        Self::with_compression(sink, what, Compression::default())
    }

    /// As [`Self::new`], compressed with `compression` (zstd in the
    /// writing thread only: no compression worker threads competing with
    /// a fixed-rate loop).
    ///
    /// # Errors
    /// [`RecordError::Mcap`].
    pub fn with_compression(
        sink: W,
        what: &str,
        compression: Compression,
    ) -> Result<Self, RecordError> {
        let writer = mcap::WriteOptions::new()
            .compression(compression.mcap())
            .compression_threads(0)
            .profile("hotcell")
            .create(sink)
            .map_err(mcap_err(what))?;
        Ok(Self {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            what: what.to_owned(),
        })
    }

    fn channel<T: Message>(&mut self, topic: &str) -> Result<u16, RecordError> {
        self.channel_of(
            topic,
            &Schema {
                name: T::TYPE_NAME,
                encoding: SCHEMA_ENCODING,
                layout: T::LAYOUT,
                message_encoding: MESSAGE_ENCODING,
            },
        )
    }

    fn channel_of(&mut self, topic: &str, schema: &Schema) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema_id = match self.schemas.get(schema.name) {
            Some(id) => *id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema.name, schema.encoding, schema.layout.as_bytes())
                    .map_err(mcap_err(&self.what))?;
                self.schemas.insert(schema.name, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, schema.message_encoding, &BTreeMap::new())
            .map_err(mcap_err(&self.what))?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Records `data`, a message of `schema` that is not one of the
    /// contract's [`Message`]s (the HAL-call tape of [`crate::replay`]), on
    /// `topic` at `log_time_ns`. A topic keeps the schema of its first
    /// message.
    ///
    /// # Errors
    /// [`RecordError::Mcap`].
    pub fn record_with_schema(
        &mut self,
        topic: &str,
        schema: &Schema,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let channel_id = self.channel_of(topic, schema)?;
        self.write(channel_id, log_time_ns, data)
    }

    fn write(&mut self, channel_id: u16, log_time_ns: u64, data: &[u8]) -> Result<(), RecordError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: log_time_ns,
                    publish_time: log_time_ns,
                },
                data,
            )
            .map_err(mcap_err(&self.what))
    }

    /// Records `msg` on `topic` at `log_time_ns` (the cell clock).
    ///
    /// # Errors
    /// [`RecordError::Mcap`].
    pub fn record<T: Message>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<(), RecordError> {
        self.record_bytes::<T>(topic, log_time_ns, bytemuck::bytes_of(msg))
    }

    fn record_bytes<T: Message>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let channel_id = self.channel::<T>(topic)?;
        self.write(channel_id, log_time_ns, data)
    }

    /// Records a metadata record (`name`: key → value), e.g. the config.
    ///
    /// # Errors
    /// [`RecordError::Mcap`].
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_owned(),
                metadata: entries,
            })
            .map_err(mcap_err(&self.what))
    }

    /// Writes the summary and flushes.
    ///
    /// # Errors
    /// [`RecordError::Mcap`].
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.writer.finish().map_err(mcap_err(&self.what))?;
        Ok(())
    }
}

/// One queued message of a [`BackgroundRecorder`].
struct Entry {
    topic: usize,
    log_time: u64,
    data: Vec<u8>,
    write: fn(&mut Recorder, &str, u64, &[u8]) -> Result<(), RecordError>,
}

fn write_entry<T: Message>(
    r: &mut Recorder,
    topic: &str,
    log_time: u64,
    data: &[u8],
) -> Result<(), RecordError> {
    r.record_bytes::<T>(topic, log_time, data)
}

/// A topic registered with [`BackgroundRecorder::topic`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic(usize);

/// A [`Recorder`] on its own thread: [`BackgroundRecorder::record`] never
/// blocks (a full queue drops the message, counted in
/// [`BackgroundRecorder::dropped`]).
pub struct BackgroundRecorder {
    tx: Option<SyncSender<Entry>>,
    thread: Option<JoinHandle<Result<u64, RecordError>>>,
    topics: Vec<String>,
    shared_topics: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    dropped: u64,
}

impl core::fmt::Debug for BackgroundRecorder {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("BackgroundRecorder")
            .field("topics", &self.topics)
            .field("dropped", &self.dropped)
            .finish_non_exhaustive()
    }
}

impl BackgroundRecorder {
    /// Starts a writer thread recording into `recorder`, with a queue of
    /// `capacity` messages.
    #[must_use]
    pub fn spawn(recorder: Recorder, capacity: usize) -> Self {
        let (tx, rx) = sync_channel::<Entry>(capacity.max(1));
        let shared_topics = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
        let topics = std::sync::Arc::clone(&shared_topics);
        let thread = std::thread::spawn(move || writer_thread(recorder, &rx, &topics));
        Self {
            tx: Some(tx),
            thread: Some(thread),
            topics: Vec::new(),
            shared_topics,
            dropped: 0,
        }
    }

    /// Registers `name` (allocates once; call before the loop).
    pub fn topic(&mut self, name: &str) -> Topic {
        if let Some(i) = self.topics.iter().position(|t| t == name) {
            return Topic(i);
        }
        self.topics.push(name.to_owned());
        if let Ok(mut t) = self.shared_topics.lock() {
            t.push(name.to_owned());
        }
        Topic(self.topics.len() - 1)
    }

    /// Queues `msg` on `topic` at `log_time_ns`; never blocks.
    pub fn record<T: Message>(&mut self, topic: Topic, log_time_ns: u64, msg: &T) {
        let Some(tx) = &self.tx else {
            self.dropped += 1;
            return;
        };
        let e = Entry {
            topic: topic.0,
            log_time: log_time_ns,
            data: bytemuck::bytes_of(msg).to_vec(),
            write: write_entry::<T>,
        };
        match tx.try_send(e) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => self.dropped += 1,
        }
    }

    /// Messages dropped so far (queue full or thread gone).
    #[must_use]
    pub const fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Drains the queue, writes the summary; returns the messages written.
    ///
    /// # Errors
    /// The writer's first error, or [`RecordError::ThreadGone`].
    pub fn finish(mut self) -> Result<u64, RecordError> {
        self.tx = None;
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) | None => Err(RecordError::ThreadGone),
        }
    }
}

fn writer_thread(
    mut recorder: Recorder,
    rx: &Receiver<Entry>,
    topics: &std::sync::Mutex<Vec<String>>,
) -> Result<u64, RecordError> {
    let mut written = 0;
    let mut first_error = None;
    let mut names: Vec<String> = Vec::new();
    while let Ok(e) = rx.recv() {
        if e.topic >= names.len()
            && let Ok(t) = topics.lock()
        {
            names.clone_from(&t);
        }
        let Some(topic) = names.get(e.topic) else {
            continue;
        };
        match (e.write)(&mut recorder, topic, e.log_time, &e.data) {
            Ok(()) => written += 1,
            Err(err) => {
                first_error.get_or_insert(err);
            }
        }
    }
    let finished = recorder.finish();
    match first_error {
        Some(e) => Err(e),
        None => finished.map(|()| written),
    }
}

/// One recorded message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recorded {
    /// The topic (service name).
    pub topic: String,
    /// Its schema's name (the message type).
    pub type_name: String,
    /// Log time, ns on the cell clock.
    pub log_time: u64,
    /// The message's bytes.
    pub data: Vec<u8>,
}

impl Recorded {
    /// The message as `T`, checked against the contract.
    ///
    /// # Errors
    /// [`RecordError::Type`], [`RecordError::Length`], [`RecordError::Decode`].
    pub fn decode<T: Message>(&self) -> Result<T, RecordError> {
        if self.type_name != T::TYPE_NAME {
            return Err(RecordError::Type {
                topic: self.topic.clone(),
                found: self.type_name.clone(),
                expected: T::TYPE_NAME,
            });
        }
        let m: T =
            bytemuck::try_pod_read_unaligned(&self.data).map_err(|_| RecordError::Length {
                topic: self.topic.clone(),
                len: self.data.len(),
                expected: size_of::<T>(),
            })?;
        m.check(&self.topic).map_err(|source| RecordError::Decode {
            topic: self.topic.clone(),
            source,
        })?;
        Ok(m)
    }
}

/// A recording read back: its messages in file order, and its metadata.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recording {
    /// Every message, in the order written.
    pub messages: Vec<Recorded>,
    /// Every metadata record: name → entries.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

impl Recording {
    /// Reads the MCAP file at `path`.
    ///
    /// # Errors
    /// [`RecordError::Io`], [`RecordError::Mcap`].
    pub fn read(path: impl AsRef<Path>) -> Result<Self, RecordError> {
        let path = path.as_ref();
        let buf = std::fs::read(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(&buf, &path.display().to_string())
    }

    /// Parses an MCAP file's bytes, `what` naming it in errors.
    ///
    /// # Errors
    /// [`RecordError::Mcap`].
    pub fn from_bytes(buf: &[u8], what: &str) -> Result<Self, RecordError> {
        let mut out = Self::default();
        for m in mcap::MessageStream::new(buf).map_err(mcap_err(what))? {
            let m = m.map_err(mcap_err(what))?;
            out.messages.push(Recorded {
                topic: m.channel.topic.clone(),
                type_name: m
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                log_time: m.log_time,
                data: m.data.into_owned(),
            });
        }
        for r in mcap::read::LinearReader::new(buf).map_err(mcap_err(what))? {
            if let mcap::records::Record::Metadata(md) = r.map_err(mcap_err(what))? {
                out.metadata.insert(md.name, md.metadata);
            }
        }
        Ok(out)
    }

    /// The messages on `topic`, decoded as `T`, with their log times.
    ///
    /// # Errors
    /// As [`Recorded::decode`].
    pub fn topic<T: Message>(&self, topic: &str) -> Result<Vec<(u64, T)>, RecordError> {
        self.messages
            .iter()
            .filter(|m| m.topic == topic)
            .map(|m| m.decode::<T>().map(|d| (m.log_time, d)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{ForceSampleMsg, HeartbeatMsg};
    use hotcell_hal::Timestamp;
    use hotcell_hal::force::{Wrench, WrenchSample};

    /// Values whose bits a text round trip could change.
    fn v(x: f64) -> [f64; 6] {
        [x, -x, x * 0.5, 1e-300, f64::MIN_POSITIVE, -0.0]
    }

    fn sample(x: f64) -> ForceSampleMsg {
        let w = v(x);
        let ws = WrenchSample {
            stamp: Timestamp::from_nanos(7),
            sequence: 3,
            wrench: Wrench::default(),
            saturated: false,
        };
        ForceSampleMsg {
            wrench: w,
            ..ForceSampleMsg::new(1, &ws)
        }
    }

    #[test]
    fn messages_round_trip_bit_for_bit() {
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut r = Recorder::new(&mut buf, "mem").unwrap();
        let a = sample(0.1 + 0.2);
        r.record("hotcell/c/ft/wrench", 5, &a).unwrap();
        r.record(
            "hotcell/c/controller/heartbeat",
            6,
            &HeartbeatMsg::new(1, 2, 3),
        )
        .unwrap();
        r.metadata(
            "config",
            BTreeMap::from([("text".to_owned(), "[cell]".to_owned())]),
        )
        .unwrap();
        r.finish().unwrap();
        let rec = Recording::from_bytes(buf.get_ref(), "mem").unwrap();
        assert_eq!(rec.messages.len(), 2);
        let back = rec.topic::<ForceSampleMsg>("hotcell/c/ft/wrench").unwrap();
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].0, 5);
        for (x, y) in back[0].1.wrench.iter().zip(a.wrench) {
            assert_eq!(x.to_bits(), y.to_bits());
        }
        assert_eq!(rec.metadata["config"]["text"], "[cell]");
        // The wrong type is refused, naming the topic.
        let e = rec.messages[1].decode::<ForceSampleMsg>().unwrap_err();
        assert!(e.to_string().contains("heartbeat"), "{e}");
    }

    #[test]
    fn background_recorder_writes_everything_queued() {
        let dir = std::env::temp_dir().join(format!("hotcell-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bg.mcap");
        let mut bg = BackgroundRecorder::spawn(Recorder::create(&path).unwrap(), 4096);
        let t = bg.topic("hotcell/c/ft/wrench");
        for i in 0..100u32 {
            bg.record(t, u64::from(i), &sample(f64::from(i)));
        }
        assert_eq!(bg.dropped(), 0);
        assert_eq!(bg.finish().unwrap(), 100);
        let rec = Recording::read(&path).unwrap();
        let got = rec.topic::<ForceSampleMsg>("hotcell/c/ft/wrench").unwrap();
        assert_eq!(got.len(), 100);
        assert_eq!(got[42].1.wrench[0].to_bits(), 42f64.to_bits());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn zstd_chunks_round_trip_bit_for_bit_and_are_smaller() {
        let write = |c: Compression| {
            let mut buf = std::io::Cursor::new(Vec::new());
            let mut r = Recorder::with_compression(&mut buf, "mem", c).unwrap();
            for i in 0..5000u32 {
                r.record(
                    "hotcell/c/ft/wrench",
                    u64::from(i),
                    &sample(f64::from(i) * 1e-3),
                )
                .unwrap();
            }
            r.finish().unwrap();
            buf.into_inner()
        };
        let plain = write(Compression::None);
        let zstd = write(Compression::Zstd);
        assert!(
            zstd.len() * 2 < plain.len(),
            "zstd {} bytes, uncompressed {}",
            zstd.len(),
            plain.len()
        );
        let a = Recording::from_bytes(&plain, "plain").unwrap();
        let b = Recording::from_bytes(&zstd, "zstd").unwrap();
        assert_eq!(a.messages.len(), 5000);
        assert_eq!(a, b);
        assert_eq!("zstd".parse::<Compression>(), Ok(Compression::Zstd));
        assert_eq!("none".parse::<Compression>(), Ok(Compression::None));
        assert!("lz5".parse::<Compression>().is_err());
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let e = Recording::from_bytes(b"not an mcap file", "junk").unwrap_err();
        assert!(e.to_string().contains("junk"), "{e}");
    }
}
