//! MCAP recordings (the ROS 2 bag format Foxglove, Lichtblick and PlotJuggler open): JSON
//! messages on topics with JSON schemas, the run's summary as metadata and as an attachment.
//! Log times are the run's own clock (virtual in a simulation), in ns.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum McapError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: MCAP: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("{path}: topic {topic}: {source}")]
    Encode { path: PathBuf, topic: String, source: serde_json::Error },
}

/// A topic of a recording (from `McapRecording::json_topic`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    index: usize,
    channel: u16,
}

/// An MCAP file being written; `finish` writes its summary (a file not finished is not readable
/// to the end).
pub struct McapRecording {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    topics: Vec<String>,
    /// Messages written per topic (the sequence numbers).
    sequence: Vec<u32>,
    /// One message's JSON, reused.
    buffer: Vec<u8>,
}

impl McapRecording {
    pub fn create(path: &Path) -> Result<McapRecording, McapError> {
        let file = File::create(path).map_err(|source| McapError::Io { path: path.to_path_buf(), source })?;
        let options = mcap::WriteOptions::new().profile("");
        let writer = mcap::Writer::with_options(BufWriter::new(file), options).map_err(|source| McapError::Mcap { path: path.to_path_buf(), source })?;
        Ok(McapRecording { path: path.to_path_buf(), writer, topics: Vec::new(), sequence: Vec::new(), buffer: Vec::new() })
    }

    fn mcap(&self) -> impl Fn(mcap::McapError) -> McapError + '_ {
        |source| McapError::Mcap { path: self.path.clone(), source }
    }

    /// A topic of JSON messages described by a JSON schema (`schema_name`: what the tools show).
    pub fn json_topic(&mut self, topic: &str, schema_name: &str, schema: &serde_json::Value) -> Result<Topic, McapError> {
        let schema_text = schema.to_string();
        let schema_id = self.writer.add_schema(schema_name, "jsonschema", schema_text.as_bytes());
        let schema_id = schema_id.map_err(self.mcap())?;
        let channel = self.writer.add_channel(schema_id, topic, "json", &BTreeMap::new());
        let channel = channel.map_err(self.mcap())?;
        self.topics.push(topic.to_string());
        self.sequence.push(0);
        Ok(Topic { index: self.topics.len() - 1, channel })
    }

    /// One message at `log_time_ns` (the run's clock).
    pub fn write(&mut self, topic: Topic, log_time_ns: u64, message: &impl Serialize) -> Result<(), McapError> {
        let index = topic.index;
        self.buffer.clear();
        serde_json::to_writer(&mut self.buffer, message).map_err(|source| McapError::Encode { path: self.path.clone(), topic: self.topics[index].clone(), source })?;
        let sequence = self.sequence[index];
        self.sequence[index] += 1;
        let header = mcap::records::MessageHeader { channel_id: topic.channel, sequence, log_time: log_time_ns, publish_time: log_time_ns };
        let result = self.writer.write_to_known_channel(&header, &self.buffer);
        result.map_err(self.mcap())
    }

    /// A named record of strings (MCAP metadata: what the tools list beside the file).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), McapError> {
        let result = self.writer.write_metadata(&mcap::records::Metadata { name: name.to_string(), metadata: entries });
        result.map_err(self.mcap())
    }

    /// A file inside the recording (MCAP attachment), as JSON.
    pub fn attach_json(&mut self, name: &str, log_time_ns: u64, value: &impl Serialize) -> Result<(), McapError> {
        let data = serde_json::to_vec_pretty(value).map_err(|source| McapError::Encode { path: self.path.clone(), topic: name.to_string(), source })?;
        self.attach_bytes(name, log_time_ns, "application/json", &data)
    }

    /// A file inside the recording (MCAP attachment) of the given media type.
    pub fn attach_bytes(&mut self, name: &str, log_time_ns: u64, media_type: &str, data: &[u8]) -> Result<(), McapError> {
        let attachment = mcap::Attachment { log_time: log_time_ns, create_time: log_time_ns, name: name.to_string(), media_type: media_type.into(), data: data.to_vec().into() };
        let result = self.writer.attach(&attachment);
        result.map_err(self.mcap())
    }

    pub fn finish(mut self) -> Result<(), McapError> {
        let result = self.writer.finish().map(drop);
        result.map_err(self.mcap())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What is written reads back with the crate's reader: topics, schemas, messages in order
    /// with their sequence numbers and log times, the metadata and the attachment.
    #[test]
    fn a_recording_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let mut rec = McapRecording::create(&path).unwrap();
        let a = rec.json_topic("/a", "A", &serde_json::json!({ "type": "object" })).unwrap();
        let b = rec.json_topic("/b", "B", &serde_json::json!({ "type": "object" })).unwrap();
        for k in 0..3u64 {
            rec.write(a, k * 1000, &serde_json::json!({ "k": k })).unwrap();
        }
        rec.write(b, 5, &serde_json::json!({ "b": true })).unwrap();
        rec.metadata("run", BTreeMap::from([("law".to_string(), "ftsm".to_string())])).unwrap();
        rec.attach_json("summary.json", 3000, &serde_json::json!({ "law": "ftsm" })).unwrap();
        rec.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let messages: Vec<mcap::Message> = mcap::MessageStream::new(&bytes).unwrap().map(Result::unwrap).collect();
        let on_a: Vec<(u32, u64, serde_json::Value)> = messages.iter().filter(|m| m.channel.topic == "/a").map(|m| (m.sequence, m.log_time, serde_json::from_slice(&m.data).unwrap())).collect();
        assert_eq!(on_a, (0..3u64).map(|k| (k as u32, k * 1000, serde_json::json!({ "k": k }))).collect::<Vec<_>>());
        let schema = messages[0].channel.schema.as_ref().unwrap();
        assert_eq!((schema.name.as_str(), schema.encoding.as_str(), messages[0].channel.message_encoding.as_str()), ("A", "jsonschema", "json"));
        assert_eq!(messages.iter().filter(|m| m.channel.topic == "/b").count(), 1);
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 4);
        assert_eq!(summary.attachment_indexes.iter().map(|a| a.name.as_str()).collect::<Vec<_>>(), ["summary.json"]);
        assert_eq!(summary.metadata_indexes.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(), ["run"]);
    }

    #[test]
    fn a_path_that_cannot_be_written_is_named() {
        let e = McapRecording::create(Path::new("/nonexistent-dir/run.mcap")).err().unwrap().to_string();
        assert!(e.starts_with("/nonexistent-dir/run.mcap: "), "{e}");
    }
}
