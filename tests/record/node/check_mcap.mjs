// Independent MCAP check with the official TypeScript reader (@mcap/core):
//   node check_mcap.mjs FILE EXPECTED_MSGS SCHEMA...
// Reads the indexed summary (throws on a missing footer), every message with CRC validation, decodes
// JSON and protobuf payloads (the latter from the file's own FileDescriptorSets), checks log_time
// order and the statistics. Prints one JSON line; exit 1 on any error.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";

const [file, expected, ...schemas] = process.argv.slice(2);
const fh = await open(file, "r");
const r = await McapIndexedReader.Initialize({
  readable: new FileHandleReadable(fh), decompressHandlers: await loadDecompressHandlers() });
const err = [], st = r.statistics, dec = new Map(), perTopic = {};
if (r.footer.summaryStart === 0n || !st) err.push("no summary/statistics");
if (r.chunkIndexes.length === 0) err.push("no chunk index");
for (const [id, c] of r.channelsById) {
  const s = r.schemasById.get(c.schemaId);
  if (!s) err.push(`${c.topic}: no schema`);
  perTopic[c.topic] = 0;
  if (c.messageEncoding === "json") dec.set(id, (b) => JSON.parse(Buffer.from(b).toString()));
  else if (c.messageEncoding === "protobuf" && s?.encoding === "protobuf") {
    const T = protobufFromBinaryDescriptor(s.data).lookupType(s.name); dec.set(id, (b) => T.decode(b));
  } else err.push(`${c.topic}: cannot decode ${c.messageEncoding}`);
}
let n = 0n, t0, t1 = 0n;
const first = {};
for await (const m of r.readMessages({ validateCrcs: true })) {
  if (m.logTime < t1) err.push(`log_time decreases at #${n}`);
  if (m.publishTime !== m.logTime) err.push(`publish_time != log_time at #${n}`);
  t0 ??= m.logTime; t1 = m.logTime; n++;
  const topic = r.channelsById.get(m.channelId).topic;
  perTopic[topic]++;
  try {
    const v = dec.get(m.channelId)?.(m.data);
    if (!(topic in first)) first[topic] = v;
  } catch (e) { err.push(`decode #${n} on ${topic}: ${e.message}`); }
}
if (st && st.messageCount !== n) err.push(`statistics ${st.messageCount} != read ${n}`);
if (expected && expected !== "-" && BigInt(expected) !== n) err.push(`expected ${expected} messages, read ${n}`);
const names = new Set([...r.schemasById.values()].map((s) => s.name));
for (const s of schemas) if (!names.has(s)) err.push(`missing schema ${s}`);
const tf = first["/tf"]?.transforms?.[0];
console.log(JSON.stringify({ ok: !err.length, err: err.slice(0, 5), messages: Number(n),
  start: String(t0), end: String(t1), schemas: [...names].sort(), per_topic: perTopic,
  first_tf: tf ? { child: tf.child_frame_id ?? tf.childFrameId, x: tf.translation.x, y: tf.translation.y, z: tf.translation.z } : null,
  first_state_step: first["/uav/state"]?.step ?? null }));
process.exit(err.length ? 1 : 0);
