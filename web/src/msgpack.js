// The msgpack subset facecast's bodies use, with the reference decoder's limits.
//
// Our own codec rather than a general one because the wire needs what general
// codecs blur: an integer and a float are different types (the reference
// decoder refuses 2.0 where it wants an int, and a STATUS carries `30.0` as a
// float64), integers reach 2^64 (WELCOME's index), and re-encoding a decoded
// body must give the same bytes (the golden vectors). Decoded values:
// nil -> null, bool, int -> number (BigInt beyond 2^53), float -> Float64,
// str -> string, bin -> Uint8Array, array -> Array, map -> Map (insertion order).
// Encoding writes what msgpack-python's packb(use_bin_type=True) writes: the
// smallest int form, float64 for floats, str8/16/32 and bin8/16/32.

import { MalformedBody, TrailingBytes } from "./errors.js";

export const MAX_BODY = 65536;
const LIMITS = { str: MAX_BODY, bin: MAX_BODY, array: 4096, map: 256 };

/** A msgpack float, kept apart from integers. */
export class Float64 {
  constructor(value) {
    this.value = value;
  }
}

/** The number in an int or Float64 (null for anything else). */
export function numberOf(v) {
  if (v instanceof Float64) return v.value;
  if (typeof v === "number") return v;
  if (typeof v === "bigint") return Number(v);
  return null;
}

const utf8 = new TextDecoder("utf-8", { fatal: true });
const utf8enc = new TextEncoder();

class Reader {
  constructor(data) {
    this.d = data;
    this.v = new DataView(data.buffer, data.byteOffset, data.byteLength);
    this.p = 0;
  }
  need(n) {
    if (this.p + n > this.d.length) throw new RangeError("unexpected end of the body");
  }
  u8() {
    this.need(1);
    return this.d[this.p++];
  }
  take(n) {
    this.need(n);
    const out = this.d.subarray(this.p, this.p + n);
    this.p += n;
    return out;
  }
  uint(n) {
    this.need(n);
    const v = this.v;
    const p = this.p;
    this.p += n;
    if (n === 1) return v.getUint8(p);
    if (n === 2) return v.getUint16(p);
    if (n === 4) return v.getUint32(p);
    return small(v.getBigUint64(p));
  }
  int(n) {
    this.need(n);
    const v = this.v;
    const p = this.p;
    this.p += n;
    if (n === 1) return v.getInt8(p);
    if (n === 2) return v.getInt16(p);
    if (n === 4) return v.getInt32(p);
    return small(v.getBigInt64(p));
  }
}

function small(big) {
  return big >= -9007199254740991n && big <= 9007199254740991n ? Number(big) : big;
}

function limit(kind, n) {
  if (n > LIMITS[kind]) throw new RangeError(`${kind} of ${n} exceeds the limit of ${LIMITS[kind]}`);
  return n;
}

function value(r, depth) {
  if (depth > 64) throw new RangeError("nesting too deep");
  const b = r.u8();
  if (b <= 0x7f) return b;
  if (b >= 0xe0) return b - 256;
  if (b >= 0x80 && b <= 0x8f) return map(r, b & 0x0f, depth);
  if (b >= 0x90 && b <= 0x9f) return array(r, b & 0x0f, depth);
  if (b >= 0xa0 && b <= 0xbf) return str(r, b & 0x1f);
  switch (b) {
    case 0xc0:
      return null;
    case 0xc2:
      return false;
    case 0xc3:
      return true;
    case 0xc4:
      return r.take(limit("bin", r.uint(1))).slice();
    case 0xc5:
      return r.take(limit("bin", r.uint(2))).slice();
    case 0xc6:
      return r.take(limit("bin", r.uint(4))).slice();
    case 0xca: {
      r.need(4);
      const f = r.v.getFloat32(r.p);
      r.p += 4;
      return new Float64(f);
    }
    case 0xcb: {
      r.need(8);
      const f = r.v.getFloat64(r.p);
      r.p += 8;
      return new Float64(f);
    }
    case 0xcc:
      return r.uint(1);
    case 0xcd:
      return r.uint(2);
    case 0xce:
      return r.uint(4);
    case 0xcf:
      return r.uint(8);
    case 0xd0:
      return r.int(1);
    case 0xd1:
      return r.int(2);
    case 0xd2:
      return r.int(4);
    case 0xd3:
      return r.int(8);
    case 0xd9:
      return str(r, r.uint(1));
    case 0xda:
      return str(r, r.uint(2));
    case 0xdb:
      return str(r, r.uint(4));
    case 0xdc:
      return array(r, r.uint(2), depth);
    case 0xdd:
      return array(r, r.uint(4), depth);
    case 0xde:
      return map(r, r.uint(2), depth);
    case 0xdf:
      return map(r, r.uint(4), depth);
    default:
      // ext types (0xc7-0xc9, 0xd4-0xd8) are refused, as max_ext_len=0 does; 0xc1 is never used
      throw new RangeError(`msgpack type byte 0x${b.toString(16)} is not allowed here`);
  }
}

function str(r, n) {
  return utf8.decode(r.take(limit("str", n)));
}

function array(r, n, depth) {
  limit("array", n);
  const out = [];
  for (let i = 0; i < n; i++) out.push(value(r, depth + 1));
  return out;
}

function map(r, n, depth) {
  limit("map", n);
  const out = new Map();
  for (let i = 0; i < n; i++) {
    const k = value(r, depth + 1);
    if (typeof k !== "string" && !(k instanceof Uint8Array)) {
      throw new RangeError(`a map key must be a string, got ${typeof k}`);
    }
    out.set(k, value(r, depth + 1));
  }
  return out;
}

/** Decode a message body (a map); MalformedBody or TrailingBytes naming `what` otherwise. */
export function unpackBody(data, what) {
  if (data.length > MAX_BODY) throw new MalformedBody(what, `body of ${data.length} bytes exceeds ${MAX_BODY}`);
  const r = new Reader(data);
  let body;
  try {
    body = value(r, 0);
  } catch (e) {
    throw new MalformedBody(what, `not a msgpack body (${e.message})`);
  }
  if (r.p !== data.length) throw new TrailingBytes(what, data.length - r.p);
  if (!(body instanceof Map)) throw new MalformedBody(what, `body must be a map, got ${kindOf(body)}`);
  return body;
}

export function kindOf(v) {
  if (v === null) return "NoneType";
  if (v instanceof Map) return "dict";
  if (Array.isArray(v)) return "list";
  if (v instanceof Uint8Array) return "bytes";
  if (v instanceof Float64) return "float";
  if (typeof v === "number" || typeof v === "bigint") return "int";
  if (typeof v === "string") return "str";
  if (typeof v === "boolean") return "bool";
  return typeof v;
}

class Writer {
  constructor() {
    this.buf = new Uint8Array(256);
    this.v = new DataView(this.buf.buffer);
    this.p = 0;
  }
  room(n) {
    if (this.p + n <= this.buf.length) return;
    let size = this.buf.length * 2;
    while (size < this.p + n) size *= 2;
    const b = new Uint8Array(size);
    b.set(this.buf.subarray(0, this.p));
    this.buf = b;
    this.v = new DataView(b.buffer);
  }
  u8(x) {
    this.room(1);
    this.buf[this.p++] = x;
  }
  bytes(b) {
    this.room(b.length);
    this.buf.set(b, this.p);
    this.p += b.length;
  }
  put(kind, x) {
    const sizes = { u8: 1, u16: 2, u32: 4, i8: 1, i16: 2, i32: 4, f64: 8, u64: 8, i64: 8 };
    const n = sizes[kind];
    this.room(n);
    const v = this.v;
    const p = this.p;
    if (kind === "u8") v.setUint8(p, x);
    else if (kind === "u16") v.setUint16(p, x);
    else if (kind === "u32") v.setUint32(p, x);
    else if (kind === "i8") v.setInt8(p, x);
    else if (kind === "i16") v.setInt16(p, x);
    else if (kind === "i32") v.setInt32(p, x);
    else if (kind === "f64") v.setFloat64(p, x);
    else if (kind === "u64") v.setBigUint64(p, BigInt(x));
    else v.setBigInt64(p, BigInt(x));
    this.p += n;
  }
  done() {
    return this.buf.slice(0, this.p);
  }
}

function writeInt(w, x) {
  const big = typeof x === "bigint";
  if (big ? x >= 0n : x >= 0) {
    if (x < 128) w.u8(Number(x));
    else if (x < 256) (w.u8(0xcc), w.put("u8", Number(x)));
    else if (x < 65536) (w.u8(0xcd), w.put("u16", Number(x)));
    else if (x < 4294967296) (w.u8(0xce), w.put("u32", Number(x)));
    else (w.u8(0xcf), w.put("u64", x));
  } else {
    if (x >= -32) w.u8(Number(x) + 256);
    else if (x >= -128) (w.u8(0xd0), w.put("i8", Number(x)));
    else if (x >= -32768) (w.u8(0xd1), w.put("i16", Number(x)));
    else if (x >= -2147483648) (w.u8(0xd2), w.put("i32", Number(x)));
    else (w.u8(0xd3), w.put("i64", x));
  }
}

function write(w, x) {
  if (x === null || x === undefined) w.u8(0xc0);
  else if (x === false) w.u8(0xc2);
  else if (x === true) w.u8(0xc3);
  else if (typeof x === "bigint") writeInt(w, x);
  else if (typeof x === "number") {
    if (!Number.isInteger(x)) throw new TypeError(`${x} is not an integer: give a Float64`);
    writeInt(w, x);
  } else if (x instanceof Float64) (w.u8(0xcb), w.put("f64", x.value));
  else if (typeof x === "string") {
    const b = utf8enc.encode(x);
    const n = b.length;
    if (n < 32) w.u8(0xa0 | n);
    else if (n < 256) (w.u8(0xd9), w.put("u8", n));
    else if (n < 65536) (w.u8(0xda), w.put("u16", n));
    else (w.u8(0xdb), w.put("u32", n));
    w.bytes(b);
  } else if (x instanceof Uint8Array) {
    const n = x.length;
    if (n < 256) (w.u8(0xc4), w.put("u8", n));
    else if (n < 65536) (w.u8(0xc5), w.put("u16", n));
    else (w.u8(0xc6), w.put("u32", n));
    w.bytes(x);
  } else if (Array.isArray(x)) {
    const n = x.length;
    if (n < 16) w.u8(0x90 | n);
    else if (n < 65536) (w.u8(0xdc), w.put("u16", n));
    else (w.u8(0xdd), w.put("u32", n));
    for (const e of x) write(w, e);
  } else {
    const entries = x instanceof Map ? [...x.entries()] : Object.entries(x);
    const n = entries.length;
    if (n < 16) w.u8(0x80 | n);
    else if (n < 65536) (w.u8(0xde), w.put("u16", n));
    else (w.u8(0xdf), w.put("u32", n));
    for (const [k, v] of entries) {
      write(w, k);
      write(w, v);
    }
  }
}

/** The msgpack bytes of `value` (see the module comment for the types). */
export function pack(value) {
  const w = new Writer();
  write(w, value);
  return w.done();
}
