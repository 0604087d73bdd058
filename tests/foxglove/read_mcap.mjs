#!/usr/bin/env node
// Read an EchoArena episode MCAP with the stack Foxglove itself uses and print what it found as JSON.
//
//   node read_mcap.mjs FILE
//
// - @mcap/core McapIndexedReader (what Foxglove opens an indexed MCAP with): header, summary, chunk index,
//   statistics, metadata and attachment indexes; every message read through the index with CRCs checked.
// - @mcap/core McapStreamReader over the whole file (Foxglove's path for files without a usable index), as a
//   second, independent pass over every record.
// - protobuf messages decoded like Foxglove's parseChannel: FileDescriptorSet.decode(schema.data) →
//   protobufjs Root.fromDescriptor → lookupType(schema.name) → decode → toObject({defaults: true}).
//   Root.fromDescriptor keeps the .proto field names, so fields are snake_case (frame_id, parent_frame_id), the
//   names Foxglove's panels look for.
// - json messages: JSON.parse, with the jsonschema parsed too.
//
// Any error (unreadable file, bad CRC, undecodable message, unknown encoding) exits 1 with a message on stderr.

import { open, readFile } from "node:fs/promises";
import zlib from "node:zlib";

import * as zstd from "@foxglove/wasm-zstd";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import protobufjs from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const IMAGE_SCHEMA = "foxglove.CompressedImage";
const JOINTS_SCHEMA = "foxglove.JointStates";
const TF_SCHEMA = "foxglove.FrameTransforms";

function fail(message) {
  process.stderr.write(`read_mcap: ${message}\n`);
  process.exit(1);
}

async function decompressHandlers() {
  await zstd.isLoaded;
  // The Python writer compresses chunks with zstd (CompressionType.ZSTD); "" (uncompressed) needs no handler.
  // Anything else makes @mcap/core throw "Unsupported compression ...", which is what we want to hear about.
  return {
    zstd: (buffer, decompressedSize) => new Uint8Array(zstd.decompress(buffer, Number(decompressedSize))),
  };
}

const hex = (bytes, n = 8) => Buffer.from(bytes.subarray(0, n)).toString("hex");
const mapToObject = (map) => Object.fromEntries([...map.entries()]);
const big = (v) => (typeof v === "bigint" ? v.toString() : v);

function timeNs(ts) {
  // toObject({longs: String}) turns int64 seconds into a decimal string.
  return (BigInt(ts.seconds) * 1_000_000_000n + BigInt(ts.nanos)).toString();
}

/** One decoder per channel, built the way Foxglove's parseChannel builds it. */
function makeDecoder(channel, schema) {
  if (channel.messageEncoding === "protobuf") {
    if (schema == null) throw new Error(`channel ${channel.topic}: protobuf without a schema`);
    if (schema.encoding !== "protobuf") {
      throw new Error(`channel ${channel.topic}: protobuf message with schema encoding ${schema.encoding}`);
    }
    const root = protobufjs.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
    root.resolveAll();
    const type = root.lookupType(schema.name);
    return (data) => type.toObject(type.decode(data), { defaults: true, longs: String });
  }
  if (channel.messageEncoding === "json") {
    if (schema != null && schema.encoding !== "jsonschema") {
      throw new Error(`channel ${channel.topic}: json message with schema encoding ${schema.encoding}`);
    }
    if (schema != null) JSON.parse(new TextDecoder().decode(schema.data)); // Foxglove parses the schema too
    return (data) => JSON.parse(new TextDecoder("utf-8", { fatal: true }).decode(data));
  }
  throw new Error(`channel ${channel.topic}: unsupported message encoding ${JSON.stringify(channel.messageEncoding)}`);
}

function imageMagic(bytes) {
  if (bytes.length >= 2 && bytes[0] === 0xff && bytes[1] === 0xd8) return "jpeg";
  if (bytes.length >= 4 && hex(bytes, 4) === "89504e47") return "png";
  return `unknown:${hex(bytes, 4)}`;
}

function transform(tf) {
  return {
    timeNs: timeNs(tf.timestamp),
    parent: tf.parent_frame_id,
    child: tf.child_frame_id,
    translation: [tf.translation.x, tf.translation.y, tf.translation.z],
    rotation: [tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w],
  };
}

async function readIndexed(path) {
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: await decompressHandlers(),
    });
    const out = {
      header: { profile: reader.header.profile, library: reader.header.library },
      summaryOk: false,
      summary: {},
      schemas: [],
      channels: [],
      counts: {},
      order: { logTimeMonotonic: true, publishEqualsLog: true, headerStampEqualsLog: true, first: null, last: null },
      images: {},
      joints: { count: 0, names: null, positions: [], timesNs: [], fields: [] },
      tf: { count: 0, messages: [] },
      rounds: [],
      metadata: {},
      attachments: [],
    };
    const stats = reader.statistics;
    out.summaryOk =
      reader.footer.summaryStart !== 0n &&
      reader.chunkIndexes.length > 0 &&
      stats != null &&
      reader.channelsById.size > 0 &&
      reader.schemasById.size > 0;
    out.summary = {
      summaryStart: big(reader.footer.summaryStart),
      summaryCrc: reader.footer.summaryCrc,
      dataEndOffset: big(reader.dataEndOffset),
      dataSectionCrc: reader.dataSectionCrc ?? null,
      chunks: reader.chunkIndexes.length,
      chunkCompression: [...new Set(reader.chunkIndexes.map((c) => c.compression))],
      chunkTimesMonotonic: reader.chunkIndexes.every(
        (c, i, all) => c.messageStartTime <= c.messageEndTime && (i === 0 || all[i - 1].messageEndTime <= c.messageStartTime),
      ),
      metadataIndexes: reader.metadataIndexes.map((m) => m.name),
      attachmentIndexes: reader.attachmentIndexes.map((a) => a.name),
      summaryOffsetOpcodes: [...reader.summaryOffsetsByOpcode.keys()].sort((a, b) => a - b),
      statistics:
        stats == null
          ? null
          : {
              messageCount: big(stats.messageCount),
              schemaCount: stats.schemaCount,
              channelCount: stats.channelCount,
              attachmentCount: stats.attachmentCount,
              metadataCount: stats.metadataCount,
              chunkCount: stats.chunkCount,
              messageStartTime: big(stats.messageStartTime),
              messageEndTime: big(stats.messageEndTime),
              channelMessageCounts: Object.fromEntries(
                [...stats.channelMessageCounts.entries()].map(([id, n]) => [reader.channelsById.get(id)?.topic ?? `#${id}`, big(n)]),
              ),
            },
    };
    for (const schema of reader.schemasById.values()) {
      out.schemas.push({ id: schema.id, name: schema.name, encoding: schema.encoding, bytes: schema.data.length });
    }
    const decoders = new Map();
    for (const channel of reader.channelsById.values()) {
      const schema = reader.schemasById.get(channel.schemaId);
      out.channels.push({
        id: channel.id,
        topic: channel.topic,
        messageEncoding: channel.messageEncoding,
        schemaName: schema?.name ?? null,
        schemaEncoding: schema?.encoding ?? null,
        metadata: mapToObject(channel.metadata),
      });
      decoders.set(channel.id, { decode: makeDecoder(channel, schema), schemaName: schema?.name, topic: channel.topic });
    }

    let prev = -1n;
    for await (const msg of reader.readMessages({ validateCrcs: true })) {
      const dec = decoders.get(msg.channelId);
      if (dec == null) throw new Error(`message on unknown channel ${msg.channelId}`);
      let obj;
      try {
        obj = dec.decode(msg.data);
      } catch (e) {
        throw new Error(`cannot decode message on ${dec.topic} at ${msg.logTime}: ${e.message}`);
      }
      out.counts[dec.topic] = (out.counts[dec.topic] ?? 0) + 1;
      if (msg.logTime < prev) out.order.logTimeMonotonic = false;
      if (msg.publishTime !== msg.logTime) out.order.publishEqualsLog = false;
      prev = msg.logTime;
      out.order.first ??= big(msg.logTime);
      out.order.last = big(msg.logTime);
      const logNs = big(msg.logTime);
      if (dec.schemaName === IMAGE_SCHEMA) {
        const img = (out.images[dec.topic] ??= { count: 0, formats: [], magic: [], frameIds: [], firstBytes: null });
        const data = obj.data ?? new Uint8Array();
        img.count += 1;
        img.firstBytes ??= hex(data, 8);
        const add = (list, v) => list.includes(v) || list.push(v);
        add(img.formats, obj.format);
        add(img.magic, imageMagic(data));
        add(img.frameIds, obj.frame_id);
        if (timeNs(obj.timestamp) !== logNs) out.order.headerStampEqualsLog = false;
      } else if (dec.schemaName === JOINTS_SCHEMA) {
        const names = obj.joints.map((j) => j.name);
        if (out.joints.names != null && JSON.stringify(names) !== JSON.stringify(out.joints.names)) {
          throw new Error(`joint names changed at ${logNs}: ${JSON.stringify(names)}`);
        }
        out.joints.names = names;
        for (const key of obj.joints.flatMap((j) => Object.keys(j))) {
          if (!out.joints.fields.includes(key)) out.joints.fields.push(key); // unset optional fields stay absent
        }
        out.joints.count += 1;
        out.joints.positions.push(obj.joints.map((j) => j.position));
        out.joints.timesNs.push(logNs);
        if (timeNs(obj.timestamp) !== logNs) out.order.headerStampEqualsLog = false;
      } else if (dec.schemaName === TF_SCHEMA) {
        const tfs = obj.transforms.map(transform);
        if (tfs.some((t) => t.timeNs !== logNs)) out.order.headerStampEqualsLog = false;
        out.tf.count += 1;
        out.tf.messages.push(tfs);
      } else if (dec.topic === "/episode/round") {
        out.rounds.push({ logTimeNs: logNs, ...obj });
      }
    }
    out.joints.first = out.joints.count ? { names: out.joints.names, positions: out.joints.positions[0] } : null;
    out.joints.last = out.joints.count ? { names: out.joints.names, positions: out.joints.positions.at(-1) } : null;
    out.tf.first = out.tf.messages[0] ?? null;
    out.tf.last = out.tf.messages.at(-1) ?? null;
    out.tf.parentFrames = [...new Set(out.tf.messages.flat().map((t) => t.parent))];
    out.tf.childFrames = [...new Set(out.tf.messages.flat().map((t) => t.child))];

    for await (const record of reader.readMetadata()) {
      if (record.name in out.metadata) throw new Error(`duplicate metadata record ${record.name}`);
      out.metadata[record.name] = mapToObject(record.metadata);
    }
    for await (const att of reader.readAttachments({ validateCrcs: true })) {
      out.attachments.push({
        name: att.name,
        mediaType: att.mediaType,
        bytes: att.data.length,
        logTime: big(att.logTime),
        createTime: big(att.createTime),
      });
    }
    return out;
  } finally {
    await handle.close();
  }
}

/** The whole file through McapStreamReader, as Foxglove reads an MCAP it cannot (or need not) index. */
async function readStream(path, dataEndOffset) {
  const bytes = await readFile(path);
  const reader = new McapStreamReader({ decompressHandlers: await decompressHandlers(), validateCrcs: true });
  reader.append(bytes);
  const records = {};
  let messages = 0;
  let dataEnd = null;
  for (let rec; (rec = reader.nextRecord()) != null; ) {
    records[rec.type] = (records[rec.type] ?? 0) + 1;
    if (rec.type === "Message") messages += 1;
    if (rec.type === "DataEnd") dataEnd = rec.dataSectionCrc;
  }
  if (!reader.done()) throw new Error("McapStreamReader stopped before the footer (truncated file?)");
  let dataSectionCrcOk = null;
  if (dataEnd != null && dataEnd !== 0 && typeof zlib.crc32 === "function") {
    // The data section CRC covers every byte before the DataEnd record (leading magic included).
    dataSectionCrcOk = (zlib.crc32(bytes.subarray(0, Number(dataEndOffset))) >>> 0) === dataEnd;
  }
  return { done: true, messages, records, dataSectionCrc: dataEnd, dataSectionCrcOk };
}

async function main() {
  const path = process.argv[2];
  if (!path || process.argv.length > 3) fail("usage: node read_mcap.mjs FILE");
  const result = { file: path, reader: "@mcap/core McapIndexedReader", ...(await readIndexed(path)) };
  result.stream = await readStream(path, BigInt(result.summary.dataEndOffset));
  if (result.stream.messages !== Object.values(result.counts).reduce((a, b) => a + b, 0)) {
    throw new Error(`stream reader saw ${result.stream.messages} messages, indexed reader ${JSON.stringify(result.counts)}`);
  }
  process.stdout.write(`${JSON.stringify(result, null, 1)}\n`);
}

main().catch((e) => fail(e?.stack ?? String(e)));
