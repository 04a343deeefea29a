// Foxglove's own WebSocket client (@foxglove/ws-protocol) against `swarm view`, as Foxglove's app
// meets it: take the server's advertisements, subscribe to every channel, decode every message
// with the schema its channel advertised (protobuf from the advertised FileDescriptorSet, by
// protobufjs; JSON by JSON.parse) and check what each topic must hold.
//
// usage: node client.js ws://HOST:PORT SECONDS TOPIC…
// Prints one JSON line: per topic its schema, encoding, messages decoded and failed, and
// whether the topic's check passed; exits 0 once every TOPIC passed, 1 at the deadline.
"use strict";

const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const [url, seconds, ...wanted] = process.argv.slice(2);
if (!url || !seconds || wanted.length === 0) {
  console.error("usage: node client.js ws://HOST:PORT SECONDS TOPIC…");
  process.exit(2);
}

// What each topic must hold, on its decoded message (field names as the advertised descriptors
// spell them).
const checks = {
  "foxglove.LaserScan": (m) => m.ranges.length === 541 && /^v\d+\/s\d+$/.test(m.frame_id),
  "foxglove.FrameTransforms": (m) => m.transforms.some((t) => t.parent_frame_id === "map" && t.child_frame_id === "v0"),
  "foxglove.PointCloud": (m) => m.point_stride > 0 && m.data.length >= m.point_stride && m.fields.length >= 2,
  "foxglove.SceneUpdate": (m) => m.entities.length > 0 && m.entities.every((e) => typeof e.id === "string"),
};
const jsonCheck = (topic, m) => (topic.startsWith("/status/") ? m.pid > 0 : typeof m === "object" && m !== null);

const textDecoder = new TextDecoder();
const channels = new Map(); // channel id → { topic, schemaName, encoding, decode }
const subscriptions = new Map(); // subscription id → channel id
const report = {};

function decoderFor(channel) {
  if (channel.encoding === "protobuf" && channel.schemaEncoding === "protobuf") {
    const bytes = Buffer.from(channel.schema, "base64");
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(bytes));
    const type = root.lookupType(channel.schemaName);
    return (data) => type.toObject(type.decode(data), { longs: Number, defaults: true });
  }
  if (channel.encoding === "json") {
    return (data) => JSON.parse(textDecoder.decode(data));
  }
  throw new Error(`${channel.topic}: encoding ${channel.encoding} / ${channel.schemaEncoding} is not one Foxglove decodes here`);
}

function finish(code) {
  for (const r of Object.values(report)) if (r.passed) delete r.first;
  console.log(JSON.stringify(report));
  client.close();
  process.exit(code);
}

const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
client.on("error", (e) => {
  console.error(`client error: ${e}`);
  finish(1);
});
client.on("advertise", (advertised) => {
  for (const c of advertised) {
    const entry = { topic: c.topic, schemaName: c.schemaName, encoding: c.encoding, decode: null };
    report[c.topic] = { schema: c.schemaName, encoding: c.encoding, decoded: 0, failed: 0, passed: false, error: null };
    try {
      entry.decode = decoderFor(c);
    } catch (e) {
      report[c.topic].error = String(e);
    }
    channels.set(c.id, entry);
    subscriptions.set(client.subscribe(c.id), c.id);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const channel = channels.get(subscriptions.get(subscriptionId));
  if (!channel || !channel.decode) return;
  const r = report[channel.topic];
  try {
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    const m = channel.decode(bytes);
    r.decoded += 1;
    const check = checks[channel.schemaName];
    r.passed ||= check ? check(m) : jsonCheck(channel.topic, m);
    // What the first message held, to show when its check never passed.
    if (r.decoded === 1) r.first = JSON.stringify(m, (k, v) => (k === "data" || k === "ranges" ? `[${v.length}]` : v)).slice(0, 400);
  } catch (e) {
    r.failed += 1;
    r.error = String(e);
  }
  if (wanted.every((t) => report[t] && report[t].passed)) finish(0);
});
setTimeout(() => finish(1), Number(seconds) * 1000);
