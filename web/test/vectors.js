// The golden vectors in the browser (and under node): every packet decoded, its fields
// given back as plain JSON for the Python side to compare with protocol.decode's, and
// encoded again, byte for byte. Bundled to dist-test/vectors.js by build.mjs.

import { frameTag } from "../src/auth.js";
import { ProtocolError } from "../src/errors.js";
import { Float64 } from "../src/msgpack.js";
import { decode, encode, frameParams } from "../src/packets.js";
import { FrameReceiver } from "../src/receiver.js";

const hex = (b) => Array.from(b, (x) => x.toString(16).padStart(2, "0")).join("");
const unhex = (s) => Uint8Array.from(s.match(/../g) ?? [], (h) => parseInt(h, 16));

function plain(v) {
  if (v instanceof Uint8Array) return { hex: hex(v) };
  if (v instanceof Int8Array) return Array.from(v);
  if (v instanceof Float64) return { float: v.value };
  if (typeof v === "bigint") return v.toString();
  if (v instanceof Map) return Object.fromEntries([...v].map(([k, x]) => [k, plain(x)]));
  if (Array.isArray(v)) return v.map(plain);
  if (v && typeof v === "object") return Object.fromEntries(Object.entries(v).map(([k, x]) => [k, plain(x)]));
  return v;
}

/** {name: {fields, params?, reencoded}} for every vector, or {error} where decoding failed. */
export function checkVectors(vectors) {
  const out = {};
  for (const [name, h] of Object.entries(vectors)) {
    const data = unhex(h);
    try {
      const p = decode(data);
      out[name] = { fields: plain(p), reencoded: hex(encode(p)) };
      if (p.type === "frame") out[name].params = frameParams(p);
    } catch (e) {
      out[name] = { error: e.message, reason: e.reason };
    }
  }
  return out;
}

/** The reason and message each input is refused with (null where accepted). */
export function refusals(hexes) {
  return hexes.map((h) => {
    try {
      decode(unhex(h));
      return null;
    } catch (e) {
      if (!(e instanceof ProtocolError)) return { reason: "UNCAUGHT " + e.constructor.name, message: e.message };
      return { reason: e.reason, message: e.message };
    }
  });
}

/** Tags for (key, index, unsigned bytes) triples, hex. */
export function tags(cases) {
  return cases.map(([k, i, u]) => hex(frameTag(unhex(k), i, unhex(u))));
}

/** Feed hex packets to one receiver (keyed with `psk` hex, or none): each one's outcome. */
export function receive(pskHex, calibrationHex, packets) {
  const r = new FrameReceiver(pskHex === null ? null : unhex(pskHex));
  const cal = decode(unhex(calibrationHex));
  r.setCalibration(cal);
  return packets.map((h) => {
    try {
      const a = r.receive(unhex(h));
      return { index: a.index, t_us: a.t_us, lost: a.lost, calibrated: a.calibrated };
    } catch (e) {
      return { reason: e.reason, message: e.message };
    }
  });
}

globalThis.facecastVectors = { checkVectors, refusals, tags, receive };
