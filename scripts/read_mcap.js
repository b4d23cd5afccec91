#!/usr/bin/env node
// Reads an MCAP recording with Foxglove's own TypeScript reader (@mcap/core's indexed reader, the
// one the Foxglove app uses, with @mcap/support's zstd) and decodes every message of every channel
// by the protobuf schema inside the file (protobufjs). Prints the messages per topic as JSON; fails
// on a channel it cannot decode.
//   node scripts/read_mcap.js FILE.mcap
const fs = require("fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers, protobufFromBinaryDescriptor } = require("@mcap/support");

async function main(path) {
  const handle = await fs.open(path, "r");
  const size = (await handle.stat()).size;
  const readable = {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buffer = new Uint8Array(Number(length));
      await handle.read(buffer, 0, Number(length), Number(offset));
      return buffer;
    },
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
  const types = new Map();
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    if (channel.messageEncoding !== "protobuf" || schema?.encoding !== "protobuf") {
      throw new Error(`${channel.topic}: encoding ${channel.messageEncoding}, schema ${schema?.name} (${schema?.encoding}), not protobuf`);
    }
    types.set(id, protobufFromBinaryDescriptor(schema.data).lookupType(schema.name));
  }
  const counts = {};
  for await (const message of reader.readMessages()) {
    // protobufjs throws on bytes that do not fit the schema.
    types.get(message.channelId).decode(message.data);
    const topic = reader.channelsById.get(message.channelId).topic;
    counts[topic] = (counts[topic] ?? 0) + 1;
  }
  const summaryCounts = Object.fromEntries([...reader.channelsById].map(([id, c]) => [c.topic, Number(reader.statistics?.channelMessageCounts.get(id) ?? 0n)]));
  for (const [topic, n] of Object.entries(summaryCounts)) {
    if ((counts[topic] ?? 0) !== n) throw new Error(`${topic}: ${counts[topic] ?? 0} messages read, the file's statistics say ${n}`);
  }
  const chunks = new Set(reader.chunkIndexes.map((c) => c.compression));
  console.log(JSON.stringify({ file: path, chunks: [...chunks], messages: counts, attachments: reader.attachmentIndexes.map((a) => a.name), metadata: reader.metadataIndexes.map((m) => m.name) }));
  await handle.close();
}

main(process.argv[2]).catch((e) => {
  console.error(`read_mcap: ${process.argv[2]}: ${e.message}`);
  process.exit(1);
});
