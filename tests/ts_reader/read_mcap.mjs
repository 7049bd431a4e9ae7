// Read an MCAP file with the official TypeScript reader and print what it saw as one JSON object.
//
//   node read_mcap.mjs FILE.mcap
//
// Two independent passes, both with CRC checks:
// - McapIndexedReader: summary, statistics, chunk indexes, and every message through the indexes
//   (log-time order): per-topic count, first and last message, and a per-topic SHA-256 digest;
// - McapStreamReader: every record front to back (file order), a count per record type and a
//   digest of all messages in file order.
// Digest of a message: `${topic}\n${logTime}\n${publishTime}\n${sequence}\n${data.length}\n` + data.
// tests/test_simlog.py computes the same digests from mcap's Python reader and compares.

import { createHash } from "node:crypto";
import { open, readFile } from "node:fs/promises";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const path = process.argv[2];
if (!path) {
  console.error("usage: node read_mcap.mjs FILE.mcap");
  process.exit(2);
}

const decoder = new TextDecoder();

function update(hash, topic, msg) {
  hash.update(`${topic}\n${msg.logTime}\n${msg.publishTime}\n${msg.sequence}\n${msg.data.length}\n`);
  hash.update(msg.data);
}

function summary(topic, msg) {
  return {
    log_time: msg.logTime.toString(),
    publish_time: msg.publishTime.toString(),
    sequence: msg.sequence,
    data: JSON.parse(decoder.decode(msg.data)),
  };
}

const decompressHandlers = await loadDecompressHandlers();

// ---- indexed pass
const handle = await open(path, "r");
const reader = await McapIndexedReader.Initialize({
  readable: new FileHandleReadable(handle),
  decompressHandlers,
});
const topics = {};
const hashes = {};
for await (const msg of reader.readMessages({ validateCrcs: true })) {
  const topic = reader.channelsById.get(msg.channelId).topic;
  let t = topics[topic];
  if (!t) {
    t = topics[topic] = { count: 0, first: summary(topic, msg), last: null };
    hashes[topic] = createHash("sha256");
  }
  t.count += 1;
  t.last = summary(topic, msg);
  update(hashes[topic], topic, msg);
}
for (const [topic, h] of Object.entries(hashes)) {
  topics[topic].digest = h.digest("hex");
}
const metadata = [];
for await (const m of reader.readMetadata()) {
  metadata.push({ name: m.name, metadata: Object.fromEntries(m.metadata) });
}
await handle.close();

const s = reader.statistics;
const out = {
  header: { profile: reader.header.profile, library: reader.header.library },
  statistics: s && {
    message_count: s.messageCount.toString(),
    schema_count: s.schemaCount,
    channel_count: s.channelCount,
    chunk_count: s.chunkCount,
    attachment_count: s.attachmentCount,
    metadata_count: s.metadataCount,
    message_start_time: s.messageStartTime.toString(),
    message_end_time: s.messageEndTime.toString(),
    channel_message_counts: Object.fromEntries(
      [...s.channelMessageCounts].map(([id, n]) => [reader.channelsById.get(id).topic, n.toString()]),
    ),
  },
  channels: [...reader.channelsById.values()].map((c) => {
    const schema = reader.schemasById.get(c.schemaId);
    return {
      id: c.id,
      topic: c.topic,
      message_encoding: c.messageEncoding,
      schema_name: schema?.name,
      schema_encoding: schema?.encoding,
    };
  }),
  chunk_indexes: reader.chunkIndexes.length,
  metadata,
  topics,
};

// ---- streaming pass
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(new Uint8Array(await readFile(path)));
const records = {};
const channels = new Map();
const fileOrder = createHash("sha256");
let messages = 0;
for (let rec; (rec = stream.nextRecord()); ) {
  records[rec.type] = (records[rec.type] ?? 0) + 1;
  if (rec.type === "Channel") {
    channels.set(rec.id, rec.topic);
  } else if (rec.type === "Message") {
    messages += 1;
    update(fileOrder, channels.get(rec.channelId), rec);
  }
}
out.stream = { done: stream.done(), records, messages, digest: fileOrder.digest("hex") };

process.stdout.write(JSON.stringify(out) + "\n");
