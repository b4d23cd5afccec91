//! MCAP recordings (the file Foxglove, Lichtblick and PlotJuggler open) through Foxglove's SDK:
//! a context's channels into a file of zstd chunks, the run's summary as metadata and
//! attachments. `read_messages`: a recording's messages decoded by the schemas inside it
//! (prost-reflect, not our encoder), for tests and checks. Log times are the run's own clock.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use foxglove::{Context, FoxgloveError, McapWriterHandle};
use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum McapError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: MCAP: {source}")]
    Sdk { path: PathBuf, source: FoxgloveError },
    #[error("{path}: {what}: {source}")]
    Encode { path: PathBuf, what: String, source: serde_json::Error },
}

/// An MCAP file taking every channel of a context; `finish` writes its summary (a file not
/// finished is not readable to the end). A write that fails mid-run (a full disk) is reported
/// by `finish`.
pub struct McapFile {
    path: PathBuf,
    handle: McapWriterHandle<ErrorKeeping>,
}

/// The file under the SDK's writer, keeping its first I/O error: the SDK's sinks only log a
/// failed write (to `tracing`, which nothing here subscribes to), so `finish` reports it.
pub struct ErrorKeeping {
    file: BufWriter<File>,
    first_error: Option<std::io::Error>,
}

impl ErrorKeeping {
    fn kept<T>(&mut self, result: std::io::Result<T>) -> std::io::Result<T> {
        if let Err(e) = &result {
            self.first_error.get_or_insert_with(|| std::io::Error::new(e.kind(), e.to_string()));
        }
        result
    }
}

impl Write for ErrorKeeping {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let result = self.file.write(buf);
        self.kept(result)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        let result = self.file.flush();
        self.kept(result)
    }
}

impl Seek for ErrorKeeping {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let result = self.file.seek(to);
        self.kept(result)
    }
}

impl McapFile {
    pub fn create(ctx: &Arc<Context>, path: &Path) -> Result<McapFile, McapError> {
        let file = File::create(path).map_err(|source| McapError::Io { path: path.to_path_buf(), source })?;
        // zstd chunks at its first level: the samples' doubles hardly compress at any level, the
        // frames and strings do at the first. Measured on a 6 s sim's file (release, 2026-12-25):
        // level 3 wrote it in ~60 ms, 3.53 MB; level 1 in ~40 ms, 3.79 MB.
        let options = foxglove::McapWriteOptions::new().profile("").compression(Some(foxglove::McapCompression::Zstd)).compression_level(1);
        let file = ErrorKeeping { file: BufWriter::new(file), first_error: None };
        let handle = ctx.mcap_writer_with_options(options).create(file).map_err(|source| McapError::Sdk { path: path.to_path_buf(), source })?;
        Ok(McapFile { path: path.to_path_buf(), handle })
    }

    fn sdk(&self) -> impl Fn(FoxgloveError) -> McapError + '_ {
        |source| McapError::Sdk { path: self.path.clone(), source }
    }

    /// A named record of strings (MCAP metadata: what the tools list beside the file).
    pub fn metadata(&self, name: &str, entries: BTreeMap<String, String>) -> Result<(), McapError> {
        self.handle.write_metadata(name, entries).map_err(self.sdk())
    }

    /// A file inside the recording (MCAP attachment), as JSON.
    pub fn attach_json(&self, name: &str, log_time_ns: u64, value: &impl Serialize) -> Result<(), McapError> {
        let data = serde_json::to_vec_pretty(value).map_err(|source| McapError::Encode { path: self.path.clone(), what: name.to_string(), source })?;
        self.attach_bytes(name, log_time_ns, "application/json", &data)
    }

    /// A file inside the recording (MCAP attachment) of the given media type.
    pub fn attach_bytes(&self, name: &str, log_time_ns: u64, media_type: &str, data: &[u8]) -> Result<(), McapError> {
        let attachment = foxglove::McapAttachment { log_time: log_time_ns, create_time: log_time_ns, name: name.into(), media_type: media_type.into(), data: data.into() };
        self.handle.attach(&attachment).map_err(self.sdk())
    }

    pub fn finish(self) -> Result<(), McapError> {
        let path = self.path;
        let mut file = self.handle.close().map_err(|source| McapError::Sdk { path: path.clone(), source })?;
        file.flush().map_err(|source| McapError::Io { path: path.clone(), source })?;
        match file.first_error.take() {
            Some(source) => Err(McapError::Io { path, source }),
            None => Ok(()),
        }
    }
}

/// One message decoded as JSON (protobuf's field names; 64-bit integers as numbers).
pub fn decode(descriptor: &prost_reflect::MessageDescriptor, data: &[u8]) -> Result<serde_json::Value, String> {
    let message = prost_reflect::DynamicMessage::decode(descriptor.clone(), data).map_err(|e| format!("{}: {e}", descriptor.full_name()))?;
    let options = prost_reflect::SerializeOptions::new().use_proto_field_name(true).stringify_64_bit_integers(false).skip_default_fields(false).use_enum_numbers(true);
    message.serialize_with_options(serde_json::value::Serializer, &options).map_err(|e| format!("{}: {e}", descriptor.full_name()))
}

/// A protobuf schema's message descriptor (its FileDescriptorSet and full name).
pub fn descriptor(schema: &mcap::Schema) -> Result<prost_reflect::MessageDescriptor, String> {
    if schema.encoding != "protobuf" {
        return Err(format!("schema {}: encoding {}, not protobuf", schema.name, schema.encoding));
    }
    let pool = prost_reflect::DescriptorPool::decode(schema.data.as_ref()).map_err(|e| format!("schema {}: {e}", schema.name))?;
    pool.get_message_by_name(&schema.name).ok_or_else(|| format!("schema {}: no such message in its descriptors", schema.name))
}

/// Every message of a recording in file order: topic, log time, the message decoded as JSON.
pub fn read_messages(bytes: &[u8]) -> Result<Vec<(String, u64, serde_json::Value)>, String> {
    let mut descriptors: HashMap<String, prost_reflect::MessageDescriptor> = HashMap::new();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(bytes).map_err(|e| e.to_string())? {
        let m = m.map_err(|e| e.to_string())?;
        let schema = m.channel.schema.as_ref().ok_or_else(|| format!("{}: no schema", m.channel.topic))?;
        if !descriptors.contains_key(&m.channel.topic) {
            descriptors.insert(m.channel.topic.clone(), descriptor(schema)?);
        }
        let value = decode(&descriptors[&m.channel.topic], &m.data)?;
        out.push((m.channel.topic.clone(), m.log_time, value));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the SDK writes reads back with the mcap crate's reader: a well-known schema's
    /// messages decoded by the schema in the file, in order with their log times, the metadata
    /// and the attachment, in compressed chunks.
    #[test]
    fn a_recording_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let ctx = Context::new();
        let file = McapFile::create(&ctx, &path).unwrap();
        let log = ctx.channel_builder("/log").build::<foxglove::schemas::Log>();
        for k in 0..3u32 {
            log.log_with_time(&foxglove::schemas::Log { message: format!("line {k}"), line: k, ..Default::default() }, u64::from(k) * 1000);
        }
        file.metadata("run", BTreeMap::from([("law".to_string(), "ftsm".to_string())])).unwrap();
        file.attach_json("summary.json", 3000, &serde_json::json!({ "law": "ftsm" })).unwrap();
        file.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let messages = read_messages(&bytes).unwrap();
        let lines: Vec<(u64, &str)> = messages.iter().map(|(_, t, v)| (*t, v["message"].as_str().unwrap())).collect();
        assert_eq!(lines, [(0, "line 0"), (1000, "line 1"), (2000, "line 2")]);
        assert_eq!(messages[2].2["line"], 2);
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 3);
        assert!(summary.chunk_indexes.iter().all(|c| c.compression == "zstd"), "{:?}", summary.chunk_indexes);
        assert_eq!(summary.attachment_indexes.iter().map(|a| a.name.as_str()).collect::<Vec<_>>(), ["summary.json"]);
        assert_eq!(summary.metadata_indexes.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(), ["run"]);
    }

    /// A full disk is reported by `finish`, naming the file (the SDK only logs its sinks' errors).
    #[test]
    fn a_write_that_fails_is_reported_at_the_end() {
        let ctx = Context::new();
        let file = McapFile::create(&ctx, Path::new("/dev/full")).unwrap();
        let log = ctx.channel_builder("/log").build::<foxglove::schemas::Log>();
        for k in 0..20_000u32 {
            log.log_with_time(&foxglove::schemas::Log { message: format!("line {k} of a run that fills the disk"), line: k, ..Default::default() }, u64::from(k));
        }
        let e = file.finish().err().expect("a write to /dev/full succeeded").to_string();
        assert!(e.starts_with("/dev/full: "), "{e}");
    }

    #[test]
    fn a_path_that_cannot_be_written_is_named() {
        let e = McapFile::create(&Context::new(), Path::new("/nonexistent-dir/run.mcap")).err().unwrap().to_string();
        assert!(e.starts_with("/nonexistent-dir/run.mcap: "), "{e}");
    }
}
