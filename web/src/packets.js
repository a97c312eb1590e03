// Every facecast packet in the browser: the header, the frame's fixed binary layout,
// the calibration and the session messages (docs/protocol.md; the reference is
// protocol/). decode() raises only ProtocolError subclasses, for any bytes; encode()
// gives the bytes the reference encoder gives (checked against tests/golden/vectors.json).
//
// Frame layout (little-endian):
//   0  3  header: magic 0xFC, version, type 0x01
//   3  1  bits 0-3 flags (HEAD_POSE 1, AUTH 2, POSE_UNSURE 4, EYES 8), bits 4-7 epoch mod 16
//   4  2  sequence number mod 2^16
//   6  4  capture time, microseconds mod 2^32
//   10 2  marker states: ten base-3 digits (0 missing, 1 measured, 2 predicted)
//   12 20 ten (h, v) int8 pairs for m2 m3 m4 m5 m6 m7 m10 m11 m12 m13; -128 invalid
//   32 12 head pose (HEAD_POSE): int16 yaw, pitch, roll (0.01 deg), x, y (0.1 px), uint16 scale (1e-4)
//   .. 6  eyes (EYES): per eye (right first) uint8 openness /200 (255 unmeasured), int8 gaze yaw, pitch (0.5 deg)
//   .. 8  tag (AUTH)

import {
  BadMagic,
  FieldOutOfRange,
  MalformedBody,
  TrailingBytes,
  Truncated,
  UnknownPacketType,
  UnsupportedVersion,
} from "./errors.js";
import { Float64, kindOf, pack, unpackBody } from "./msgpack.js";

export const MAGIC = 0xfc;
export const SUPPORTED_VERSIONS = [1, 2];
export const SESSION_VERSIONS = [2];
export const CURRENT_VERSION = 2;
export const TYPES = {
  frame: 0x01,
  calibration: 0x02,
  hello: 0x10,
  welcome: 0x11,
  auth: 0x12,
  auth_ok: 0x13,
  subscribe: 0x14,
  unsubscribe: 0x15,
  recalibrate: 0x16,
  status_request: 0x17,
  status: 0x18,
  bye: 0x19,
  error: 0x1a,
};
const NAMES = Object.fromEntries(Object.entries(TYPES).map(([k, v]) => [v, k]));

export const FLAG = { HEAD_POSE: 1, AUTH: 2, POSE_UNSURE: 4, EYES: 8 };
const KNOWN_FLAGS = 15;
export const EXTENSIONS = ["eyes", "pose_unsure"];
export const N_MARKERS = 14;
export const REFERENCE = [0, 1, 8, 9];
export const EXPRESSION = [2, 3, 4, 5, 6, 7, 10, 11, 12, 13];
export const SCALE = 127;
export const TAG_SIZE = 8;
export const SEQ_MOD = 65536;
export const TIME_MOD = 4294967296;
export const EPOCH_MOD = 16;
const STATES_LIMIT = 59049;
const LAYOUT_ID = 1;
const METRIC_NAMES = ["face_width", "face_height", "forehead_height", "mouth_width", "brow_separation"];
const NONCE_SIZE = 16;
const PROOF_SIZE = 32;

// --------------------------------------------------------------------------- quantisation

/** One parameter in [-1, 1] to its signed byte: round(v * 127), clamped to [-127, 127]. */
export function quantise(v) {
  if (Number.isNaN(v)) throw new RangeError("cannot quantise NaN: mark the marker missing instead");
  const q = Math.floor(v * SCALE + 0.5);
  return q < -SCALE ? -SCALE : q > SCALE ? SCALE : q;
}

/** The parameter a byte (-127..127) stands for. */
export function dequantise(q) {
  return q / SCALE;
}

// --------------------------------------------------------------------------- marker states

const DEC = [];
const ENC = new Map();
for (let code = 0; code < 243; code++) {
  let v = 0;
  let p = 0;
  let c = code;
  for (let i = 0; i < 5; i++) {
    const d = c % 3;
    c = Math.floor(c / 3);
    if (d) v |= 1 << i;
    if (d === 2) p |= 1 << i;
  }
  DEC.push([v, p]);
  ENC.set(v * 32 + p, code);
}

export function packStates(valid, predicted) {
  return ENC.get((valid & 31) * 32 + (predicted & 31)) + 243 * ENC.get((valid >> 5) * 32 + (predicted >> 5));
}

export function unpackStates(code) {
  const [vl, pl] = DEC[code % 243];
  const [vh, ph] = DEC[Math.floor(code / 243)];
  return [vl | (vh << 5), pl | (ph << 5)];
}

// --------------------------------------------------------------------------- header

export function parseHeader(data) {
  if (data.length < 3) throw new Truncated("packet header", 3, data.length);
  const [magic, version, ptype] = data;
  if (magic !== MAGIC) throw new BadMagic(data.subarray(0, 1));
  if (!(ptype in NAMES)) throw new UnknownPacketType(ptype);
  if (!SUPPORTED_VERSIONS.includes(version) && ptype !== TYPES.hello) {
    throw new UnsupportedVersion(version, SUPPORTED_VERSIONS);
  }
  return [version, ptype];
}

function header(type, version = CURRENT_VERSION) {
  return new Uint8Array([MAGIC, version, TYPES[type]]);
}

function concat(...parts) {
  const n = parts.reduce((s, p) => s + p.length, 0);
  const out = new Uint8Array(n);
  let o = 0;
  for (const p of parts) {
    out.set(p, o);
    o += p.length;
  }
  return out;
}

// --------------------------------------------------------------------------- frame

const POSE_RANGES = {
  yaw: "[-180, 180] degrees",
  pitch: "[-180, 180] degrees",
  roll: "[-180, 180] degrees",
  x: "[-3276.8, 3276.7] px",
  y: "[-3276.8, 3276.7] px",
  scale: "(0, 6.5535]",
};

function unpackEye(v, off, side) {
  const o = v.getUint8(off);
  const yaw = v.getInt8(off + 1);
  const pitch = v.getInt8(off + 2);
  const unseen = (yaw === -128) + (pitch === -128);
  if (unseen === 1) {
    throw new FieldOutOfRange(`eyes.${side}.gaze`, [yaw, pitch], "-128 in both bytes (iris not seen) or in neither");
  }
  if (o === 255) {
    if (!unseen) throw new FieldOutOfRange(`eyes.${side}.gaze`, [yaw, pitch], "-128, -128 for an eye not measured");
    return null;
  }
  if (o > 200) throw new FieldOutOfRange(`eyes.${side}.openness`, o, "[0, 200] or 255");
  return { openness: o / 200, gaze: unseen ? null : [yaw / 2, pitch / 2] };
}

/** Decode a frame packet whose header was checked: {seq, t_us, epoch, valid, predicted, q, ...}. */
export function decodeFrame(data, version) {
  const n = data.length;
  if (n < 32) throw new Truncated("frame packet", 32, n);
  const v = new DataView(data.buffer, data.byteOffset, n);
  const fe = data[3];
  const flags = fe & 0x0f;
  if (flags & ~KNOWN_FLAGS) throw new FieldOutOfRange("flags", flags, "known flag bits 0xf");
  if (flags & 4 && !(flags & 1)) {
    throw new FieldOutOfRange("flags", flags, "the pose-unsure bit 0x4 only with a head pose 0x1");
  }
  const states = v.getUint16(10, true);
  if (states >= STATES_LIMIT) throw new FieldOutOfRange("marker states", states, `< 3**10 = ${STATES_LIMIT}`);
  const q = new Int8Array(data.buffer.slice(data.byteOffset + 12, data.byteOffset + 32));
  const bad = q.indexOf(-128);
  if (bad >= 0) throw new FieldOutOfRange(`q[${bad}]`, -128, "[-127, 127]");
  let expected = 32;
  if (flags & 1) expected += 12;
  if (flags & 8) expected += 6;
  if (flags & 2) expected += TAG_SIZE;
  if (n < expected) throw new Truncated("frame packet", expected, n);
  if (n > expected) throw new TrailingBytes("frame packet", n - expected);
  let headPose = null;
  if (flags & 1) {
    const yaw = v.getInt16(32, true);
    const pitch = v.getInt16(34, true);
    const roll = v.getInt16(36, true);
    for (const [name, val] of [["yaw", yaw], ["pitch", pitch], ["roll", roll]]) {
      if (val < -18000 || val > 18000) throw new FieldOutOfRange(`head_pose.${name}`, val / 100, POSE_RANGES[name]);
    }
    const scale = v.getUint16(42, true);
    if (scale === 0) throw new FieldOutOfRange("head_pose.scale", 0.0, POSE_RANGES.scale);
    headPose = {
      yaw: yaw / 100,
      pitch: pitch / 100,
      roll: roll / 100,
      x: v.getInt16(38, true) / 10,
      y: v.getInt16(40, true) / 10,
      scale: scale / 10000,
    };
  }
  let eyes = null;
  if (flags & 8) {
    const at = flags & 1 ? 44 : 32;
    eyes = { right: unpackEye(v, at, "right"), left: unpackEye(v, at + 3, "left") };
  }
  const [valid, predicted] = unpackStates(states);
  return {
    type: "frame",
    seq: v.getUint16(4, true),
    t_us: v.getUint32(6, true),
    epoch: fe >> 4,
    valid,
    predicted,
    q,
    headPose,
    tag: flags & 2 ? data.slice(n - TAG_SIZE) : null,
    version,
    eyes,
    poseUnsure: Boolean(flags & 4),
  };
}

/** The 14 parameters [h, v] (null where missing or reference), layout order. */
export function frameParams(p) {
  const out = new Array(N_MARKERS).fill(null);
  for (let i = 0; i < EXPRESSION.length; i++) {
    if ((p.valid >> i) & 1) out[EXPRESSION[i]] = [p.q[2 * i] / SCALE, p.q[2 * i + 1] / SCALE];
  }
  return out;
}

function packEye(eye, side) {
  if (eye === null || eye === undefined) return [255, -128, -128];
  const o = eye.openness;
  if (!(o >= 0 && o <= 1)) throw new FieldOutOfRange(`eyes.${side}.openness`, o, "[0, 1]");
  if (!eye.gaze) return [pyRound(o * 200), -128, -128];
  const [yaw, pitch] = eye.gaze;
  for (const [name, val] of [["yaw", yaw], ["pitch", pitch]]) {
    if (!(val >= -63.5 && val <= 63.5)) throw new FieldOutOfRange(`eyes.${side}.gaze.${name}`, val, "[-63.5, 63.5] degrees");
  }
  return [pyRound(o * 200), pyRound(yaw * 2), pyRound(pitch * 2)];
}

/** Python's round(): half to even, as the reference encoder rounds the pose and eyes. */
export function pyRound(x) {
  const r = Math.round(x);
  return Math.abs(x % 1) === 0.5 && r % 2 !== 0 ? r - 1 : r;
}

/** Frame bytes; withTag=false gives the bytes a tag is computed over (AUTH flag set, no tag). */
export function encodeFrame(p, withTag = true) {
  const pose = p.headPose ?? null;
  const eyes = p.eyes ?? null;
  const tag = p.tag ?? null;
  if (p.poseUnsure && !pose) throw new FieldOutOfRange("pose_unsure", true, "only with a head pose");
  const flags = (pose ? 1 : 0) | (tag || !withTag ? 2 : 0) | (p.poseUnsure ? 4 : 0) | (eyes ? 8 : 0);
  const n = 32 + (pose ? 12 : 0) + (eyes ? 6 : 0) + (withTag && tag ? TAG_SIZE : 0);
  const out = new Uint8Array(n);
  const v = new DataView(out.buffer);
  out.set([MAGIC, p.version ?? CURRENT_VERSION, TYPES.frame, flags | (p.epoch << 4)]);
  v.setUint16(4, p.seq, true);
  v.setUint32(6, p.t_us, true);
  v.setUint16(10, packStates(p.valid, p.predicted), true);
  out.set(new Uint8Array(p.q.buffer, p.q.byteOffset, 20), 12);
  let at = 32;
  if (pose) {
    const vals = [pose.yaw * 100, pose.pitch * 100, pose.roll * 100, pose.x * 10, pose.y * 10].map(pyRound);
    vals.forEach((x, i) => v.setInt16(at + 2 * i, x, true));
    v.setUint16(at + 10, pyRound(pose.scale * 10000), true);
    at += 12;
  }
  if (eyes) {
    const b = [...packEye(eyes.right, "right"), ...packEye(eyes.left, "left")];
    v.setUint8(at, b[0]);
    v.setInt8(at + 1, b[1]);
    v.setInt8(at + 2, b[2]);
    v.setUint8(at + 3, b[3]);
    v.setInt8(at + 4, b[4]);
    v.setInt8(at + 5, b[5]);
    at += 6;
  }
  if (withTag && tag) out.set(tag, at);
  return out;
}

// --------------------------------------------------------------------------- body fields

class Fields {
  constructor(body, what) {
    this.body = body;
    this.what = what;
  }
  get(key, optional) {
    if (!this.body.has(key)) {
      if (optional) return undefined;
      throw new MalformedBody(this.what, `missing required field '${key}'`);
    }
    return this.body.get(key);
  }
  int(key, lo, hi, optional = false) {
    const v = this.get(key, optional);
    if (v === undefined || (v === null && optional)) return undefined;
    if (!(typeof v === "number" || typeof v === "bigint")) throw new FieldOutOfRange(key, v, "an integer");
    if ((lo !== undefined && v < lo) || (hi !== undefined && v > hi)) throw new FieldOutOfRange(key, v, `[${lo}, ${hi}]`);
    return v;
  }
  str(key, maxLen = 256, optional = false) {
    const v = this.get(key, optional);
    if (v === undefined || (v === null && optional)) return "";
    if (typeof v !== "string" || v.length > maxLen) {
      throw new FieldOutOfRange(key, v, `a string of at most ${maxLen} characters`);
    }
    return v;
  }
  bytes(key, size) {
    const v = this.get(key, false);
    if (!(v instanceof Uint8Array) || (size !== undefined && v.length !== size)) {
      throw new FieldOutOfRange(key, v, `${size} bytes`);
    }
    return v;
  }
  bool(key) {
    const v = this.get(key, false);
    if (typeof v !== "boolean") throw new FieldOutOfRange(key, v, "true or false");
    return v;
  }
  list(key, length, optional = false) {
    const v = this.get(key, optional);
    if (v === undefined || (v === null && optional)) return undefined;
    if (!Array.isArray(v) || (length !== undefined && v.length !== length)) {
      throw new FieldOutOfRange(key, v, length ? `a list of ${length} entries` : "a list");
    }
    return v;
  }
  map(key) {
    const v = this.get(key, false);
    if (!(v instanceof Map)) throw new FieldOutOfRange(key, v, "a map");
    return v;
  }
}

function checkFloat(key, v, lo, hi) {
  let x;
  if (v instanceof Float64) x = v.value;
  else if (typeof v === "number") x = v;
  else throw new FieldOutOfRange(key, v, "a finite number");
  if (!Number.isFinite(x)) throw new FieldOutOfRange(key, x, "a finite number");
  if ((lo !== undefined && x < lo) || (hi !== undefined && x > hi)) throw new FieldOutOfRange(key, x, `[${lo}, ${hi}]`);
  return x;
}

function checkPoint(key, v) {
  if (!Array.isArray(v) || v.length !== 2) throw new FieldOutOfRange(key, v, "an [x, y] pair");
  return [checkFloat(key + "[0]", v[0], -1e6, 1e6), checkFloat(key + "[1]", v[1], -1e6, 1e6)];
}

function sameList(a, b) {
  return a.length === b.length && a.every((x, i) => x === b[i]);
}

// --------------------------------------------------------------------------- calibration

function decodeCalibration(data, version) {
  const what = "calibration packet";
  const f = new Fields(unpackBody(data.subarray(3), what), what);
  const v = f.int("v");
  if (v !== version) throw new FieldOutOfRange("v", v, `equal to the header version ${version}`);
  const layout = f.int("layout");
  if (layout !== LAYOUT_ID) throw new FieldOutOfRange("layout", layout, `the only known layout id ${LAYOUT_ID}`);
  const size = f.list("size", 2);
  size.forEach((s, i) => {
    if (typeof s !== "number" || !(s > 0 && s <= 65535)) throw new FieldOutOfRange(`size[${i}]`, s, "[1, 65535] pixels");
  });
  const neutral = f.list("neutral", N_MARKERS).map((xy, i) => checkPoint(`neutral[${i}]`, xy));
  const mm = f.map("metrics");
  const metrics = {};
  for (const k of METRIC_NAMES) {
    if (!mm.has(k)) throw new MalformedBody(what, `metrics lacks '${k}'`);
    metrics[k] = checkFloat(`metrics.${k}`, mm.get(k), 1, 1e5);
  }
  const ref = f.list("ref");
  const expr = f.list("expr");
  if (!sameList(ref, REFERENCE)) throw new FieldOutOfRange("ref", ref, `[${REFERENCE.join(", ")}] for layout 1`);
  if (!sameList(expr, EXPRESSION)) throw new FieldOutOfRange("expr", expr, `[${EXPRESSION.join(", ")}] for layout 1`);
  const maxima = f.list("maxima", N_MARKERS).map((m, i) => {
    if (REFERENCE.includes(i)) {
      if (m !== null) throw new FieldOutOfRange(`maxima[${i}]`, m, "nil for a reference marker");
      return null;
    }
    if (!Array.isArray(m) || m.length !== 2) throw new FieldOutOfRange(`maxima[${i}]`, m, "an [h, v] pair");
    return [checkFloat(`maxima[${i}]`, m[0], 1e-3, 1e5), checkFloat(`maxima[${i}]`, m[1], 1e-3, 1e5)];
  });
  const t0 = f.int("t0", 0, 2n ** 63n - 1n, true);
  return {
    type: "calibration",
    sessionId: f.bytes("sid", 8),
    epoch: f.int("epoch", 0, 2 ** 32 - 1),
    imageSize: [size[0], size[1]],
    neutral,
    metrics,
    maxima,
    tracker: f.str("tracker"),
    trackerVersion: f.str("tver"),
    t0: t0 === undefined ? null : Number(t0),
    version,
  };
}

function encodeCalibration(c) {
  const body = new Map([
    ["v", c.version],
    ["sid", c.sessionId],
    ["epoch", c.epoch],
    ["layout", LAYOUT_ID],
    ["size", [...c.imageSize]],
    ["neutral", c.neutral.map(([x, y]) => [new Float64(x), new Float64(y)])],
    ["metrics", new Map(METRIC_NAMES.map((k) => [k, new Float64(c.metrics[k])]))],
    ["maxima", c.maxima.map((m) => (m === null ? null : [new Float64(m[0]), new Float64(m[1])]))],
    ["ref", [...REFERENCE]],
    ["expr", [...EXPRESSION]],
    ["tracker", c.tracker],
    ["tver", c.trackerVersion],
  ]);
  if (c.t0 !== null && c.t0 !== undefined) body.set("t0", c.t0);
  return concat(header("calibration", c.version), pack(body));
}

// --------------------------------------------------------------------------- session messages

const EXT_MAX = 16;

function checkExt(ext) {
  if (ext.length > EXT_MAX || !ext.every((e) => typeof e === "string" && e.length > 0 && e.length <= 32)) {
    throw new FieldOutOfRange("ext", ext, "at most 16 names of 1 to 32 characters");
  }
}

// One entry per message: its body from the fields, and back (checked as the reference checks).
const MESSAGES = {
  hello: {
    body: (m) => new Map([["versions", [...m.versions]], ["nonce", m.nonce], ["peer", m.peer ?? ""]]),
    headerVersion: (m) => Math.max(...m.versions),
    decode: (f) => {
      const vs = f.list("versions");
      if (!vs.length || vs.length > 64 || !vs.every((x) => typeof x === "number" && x > 0 && x < 256)) {
        throw new FieldOutOfRange("versions", vs, "1 to 64 versions in [1, 255]");
      }
      return { versions: vs, nonce: f.bytes("nonce", NONCE_SIZE), peer: f.str("peer", 256, true) };
    },
  },
  welcome: {
    body: (m) => {
      const b = new Map([["version", m.version], ["sid", m.sessionId], ["nonce", m.nonce], ["auth", m.auth], ["peer", m.peer ?? ""]]);
      if (m.version >= 2) {
        b.set("index", m.firstIndex);
        b.set("udp", m.udpPort);
      }
      return b;
    },
    decode: (f) => {
      const version = f.int("version", 1, 255);
      const m = { version, sessionId: f.bytes("sid", 8), nonce: f.bytes("nonce", NONCE_SIZE), auth: f.bool("auth"), peer: f.str("peer", 256, true), firstIndex: 0, udpPort: 0 };
      if (version >= 2) {
        m.firstIndex = f.int("index", 0, 2n ** 63n - 1n);
        m.udpPort = f.int("udp", 1, 65535);
      }
      return m;
    },
  },
  auth: { body: (m) => new Map([["proof", m.proof]]), decode: (f) => ({ proof: f.bytes("proof", PROOF_SIZE) }) },
  auth_ok: { body: (m) => new Map([["proof", m.proof]]), decode: (f) => ({ proof: f.bytes("proof", PROOF_SIZE) }) },
  subscribe: {
    body: (m) => {
      const b = new Map([["port", m.port]]);
      if (m.ext && m.ext.length) {
        checkExt(m.ext);
        b.set("ext", [...m.ext]);
      }
      return b;
    },
    decode: (f) => {
      const port = f.int("port", 1, 65535);
      const ext = f.list("ext", undefined, true);
      if (ext === undefined) return { port, ext: [] };
      checkExt(ext);
      return { port, ext };
    },
  },
  unsubscribe: { body: () => new Map(), decode: () => ({}) },
  recalibrate: { body: () => new Map(), decode: () => ({}) },
  status_request: { body: () => new Map(), decode: () => ({}) },
  status: { body: (m) => new Map([["fields", m.fields]]), decode: (f) => ({ fields: f.map("fields") }) },
  bye: { body: (m) => new Map([["reason", m.reason ?? ""]]), decode: (f) => ({ reason: f.str("reason", 1024, true) }) },
  error: {
    body: (m) => new Map([["code", m.code], ["reason", m.reason]]),
    decode: (f) => ({ code: f.int("code", 0, 65535), reason: f.str("reason", 1024) }),
  },
};

// --------------------------------------------------------------------------- encode / decode

/** Decode one packet. Throws only ProtocolError subclasses, for any bytes. */
export function decode(data) {
  if (!(data instanceof Uint8Array)) throw new FieldOutOfRange("data", kindOf(data), "bytes-like");
  const [version, ptype] = parseHeader(data);
  const type = NAMES[ptype];
  if (type === "frame") return decodeFrame(data, version);
  if (type === "calibration") return decodeCalibration(data, version);
  const what = `${type} message`;
  const m = MESSAGES[type].decode(new Fields(unpackBody(data.subarray(3), what), what));
  m.type = type;
  return m;
}

/** The bytes of any packet decode() gives (or one built with the same fields). */
export function encode(p) {
  if (p.type === "frame") return encodeFrame(p);
  if (p.type === "calibration") return encodeCalibration(p);
  const m = MESSAGES[p.type];
  if (!m) throw new TypeError(`not a facecast packet: ${p.type}`);
  const version = m.headerVersion ? m.headerVersion(p) : CURRENT_VERSION;
  return concat(header(p.type, version), pack(m.body(p)));
}

export { concat };
