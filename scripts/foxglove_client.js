#!/usr/bin/env node
// A live viewer from another implementation: Foxglove's own TypeScript client
// (@foxglove/ws-protocol over the `ws` package) connects to a `--live` server, subscribes to the
// given topics and decodes each message by the protobuf schema the server advertised (protobufjs).
// Writes one JSON line per message (topic, log time in ns, the message) to --out, and prints what
// it received per topic when the server closes the connection.
//   node scripts/foxglove_client.js ws://127.0.0.1:8765 --topics /controller,/platform --out FILE
//        [--connect-timeout S] [--stall-after N --stall-for S]
// --stall-after N: after N messages stop reading the socket for --stall-for seconds, then drop
// the connection (a viewer that hangs and goes).
const fs = require("fs");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { WebSocket } = require("ws");
const { protobufFromBinaryDescriptor } = require("@mcap/support");

const args = process.argv.slice(2);
const url = args[0];
const option = (name, fallback) => (args.indexOf(name) >= 0 ? args[args.indexOf(name) + 1] : fallback);
const topics = new Set(option("--topics", "/controller").split(","));
const out = option("--out", null) ? fs.createWriteStream(option("--out")) : null;
const connectTimeoutMs = Number(option("--connect-timeout", "30")) * 1000;
const stallAfter = Number(option("--stall-after", "0"));
const stallForMs = Number(option("--stall-for", "0")) * 1000;
const started = Date.now();
const counts = {};
let total = 0;

function fail(why) {
  console.error(`foxglove_client: ${why}`);
  process.exit(1);
}

function connect() {
  // The SDK's server speaks the protocol as foxglove.sdk.v1 (the spec's foxglove.websocket.v1).
  const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
  ws.on("error", () => {});
  ws.on("unexpected-response", () => {});
  const client = new FoxgloveClient({ ws });
  const decoders = new Map();
  let opened = false;
  client.on("open", () => {
    opened = true;
    console.error(`foxglove_client: connected to ${url} (${ws.protocol})`);
  });
  client.on("serverInfo", (info) => {
    if ((info.capabilities ?? []).length > 0) fail(`the server offers capabilities ${JSON.stringify(info.capabilities)}: a viewer could do more than watch`);
  });
  client.on("advertise", (channels) => {
    for (const channel of channels) {
      if (!topics.has(channel.topic)) continue;
      if (channel.encoding !== "protobuf") fail(`${channel.topic}: encoding ${channel.encoding}`);
      const type = protobufFromBinaryDescriptor(Buffer.from(channel.schema, "base64")).lookupType(channel.schemaName);
      decoders.set(client.subscribe(channel.id), { topic: channel.topic, type });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const { topic, type } = decoders.get(subscriptionId);
    const message = type.toObject(type.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength)), { longs: Number, defaults: true, arrays: true });
    counts[topic] = (counts[topic] ?? 0) + 1;
    total += 1;
    if (out) out.write(JSON.stringify({ topic, log_time_ns: timestamp.toString(), message }) + "\n");
    if (stallAfter > 0 && total === stallAfter) {
      console.error(`foxglove_client: stalling (not reading) for ${stallForMs / 1000} s`);
      ws._socket.pause();
      setTimeout(() => {
        console.error("foxglove_client: dropping the connection");
        ws.terminate();
      }, stallForMs);
    }
  });
  client.on("close", () => {
    if (!opened) {
      if (Date.now() - started > connectTimeoutMs) fail(`no server at ${url} within ${connectTimeoutMs / 1000} s`);
      setTimeout(connect, 50);
      return;
    }
    const done = () => {
      console.log(JSON.stringify({ url, received: counts }));
      process.exit(0);
    };
    if (out) out.end(done);
    else done();
  });
}

connect();
