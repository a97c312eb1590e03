// The pre-shared key in the browser: key derivations, handshake proofs, frame tags and
// the room calibration proof, exactly as protocol/auth.py and protocol/rooms.py
// (docs/protocol.md, "Authentication"). HMAC-SHA256 is @noble/hashes' (synchronous,
// and it works on pages served over plain http, where WebCrypto is not offered).

import { hmac } from "@noble/hashes/hmac.js";
import { sha256 } from "@noble/hashes/sha2.js";

import { BadTag, MissingTag, Replay } from "./errors.js";
import { concat, TAG_SIZE } from "./packets.js";

const text = new TextEncoder();

function be64(index) {
  const out = new Uint8Array(8);
  new DataView(out.buffer).setBigUint64(0, BigInt(index));
  return out;
}

function be16(x) {
  return new Uint8Array([(x >> 8) & 0xff, x & 0xff]);
}

export function mac(key, ...parts) {
  const h = hmac.create(sha256, key);
  for (const p of parts) h.update(p);
  return h.digest();
}

/** v2 frame key of one connection (both handshake nonces make it unique to it). */
export function connectionKey(psk, sessionId, clientNonce, serverNonce) {
  return mac(psk, text.encode("facecast v2 frame key\0"), sessionId, clientNonce, serverNonce);
}

/** The key of a recording's or a room's frames in session `sessionId`. */
export function streamKey(psk, sessionId, version = 2) {
  if (version < 2) return mac(psk, text.encode("facecast v1 frame key\0"), sessionId);
  return mac(psk, text.encode("facecast v2 stream key\0"), sessionId);
}

/** The handshake proof of `role` ("client" or "server"), v2: over WELCOME's index and udp port too. */
export function handshakeProof(psk, role, clientNonce, serverNonce, sessionId, firstIndex, udpPort) {
  return mac(psk, text.encode(`facecast v2 ${role}\0`), clientNonce, serverNonce, sessionId, be64(firstIndex), be16(udpPort));
}

/** Constant-time equality of two byte strings. */
export function sameBytes(a, b) {
  if (a.length !== b.length) return false;
  let d = 0;
  for (let i = 0; i < a.length; i++) d |= a[i] ^ b[i];
  return d === 0;
}

/** The 8-byte tag of a frame: HMAC(key, index_be64 + the packet up to the tag), truncated. */
export function frameTag(key, index, unsigned) {
  return mac(key, be64(index), unsigned).subarray(0, TAG_SIZE);
}

/** Throws unless the decoded frame `packet` (bytes `data`) carries the right tag for `index`. */
export function verifyFrame(key, index, data, packet) {
  if (!packet.tag) throw new MissingTag(index);
  if (!sameBytes(frameTag(key, index, data.subarray(0, data.length - TAG_SIZE)), packet.tag)) throw new BadTag(index);
}

/** Signs frames under one key with the key's HMAC state made once. */
export class FrameSigner {
  constructor(key) {
    this.mac = hmac.create(sha256, key);
  }
  sign(index, unsigned) {
    const m = this.mac.clone();
    m.update(be64(index));
    m.update(unsigned);
    return concat(unsigned, m.digest().subarray(0, TAG_SIZE));
  }
}

const ROOM_LABEL = text.encode("facecast v2 room calibration\0");
const ROOM_KEY_LABEL = text.encode("facecast v2 room key\0");

/** One performer's key in one room (protocol/rooms.py derive_room_key): its frames and proofs. */
export function roomKey(streamKeyBytes, room, performer) {
  const r = text.encode(room);
  const p = text.encode(performer);
  return mac(streamKeyBytes, ROOM_KEY_LABEL, new Uint8Array([r.length]), r, new Uint8Array([p.length]), p);
}

/** The proof of a room calibration message under the room key (protocol/rooms.py calibration_proof). */
export function calibrationProof(key, nonce, index, packet) {
  return mac(key, ROOM_LABEL, new Uint8Array([nonce.length]), nonce, be64(index), packet);
}

/** Extends 16-bit sequence numbers to 64-bit indices (RFC 3711 section 3.3.1 style). */
export class SequenceExtender {
  constructor(highest = null) {
    this.highest = highest;
  }
  estimate(seq) {
    if (this.highest === null) return seq;
    const roc = Math.floor(this.highest / 65536);
    const sl = this.highest % 65536;
    let v = roc;
    if (sl < 32768) {
      if (seq - sl > 32768) v = roc - 1;
    } else if (sl - 32768 > seq) v = roc + 1;
    return Math.max(v, 0) * 65536 + seq;
  }
  commit(index) {
    if (this.highest === null || index > this.highest) this.highest = index;
  }
}

/** Accepted indices within `size` of the highest: repeats and older ones are refused. */
export class ReplayWindow {
  constructor(size = 256) {
    this.size = size;
    this.highest = -1;
    this.bits = 0n; // bit i set: index highest - i accepted
    this.mask = (1n << BigInt(size)) - 1n;
  }
  seen(index) {
    if (this.highest < 0 || index > this.highest) return false;
    const age = this.highest - index;
    return age < this.size && Boolean((this.bits >> BigInt(age)) & 1n);
  }
  check(index) {
    if (this.highest < 0 || index > this.highest) return;
    const age = this.highest - index;
    if (age >= this.size || (this.bits >> BigInt(age)) & 1n) throw new Replay(index);
  }
  accept(index) {
    this.check(index);
    if (index > this.highest) {
      const shift = this.highest >= 0 ? index - this.highest : 0;
      this.bits = shift >= this.size ? 1n : ((this.bits << BigInt(shift)) | 1n) & this.mask;
      this.highest = index;
    } else {
      this.bits |= 1n << BigInt(this.highest - index);
    }
  }
}

/** Random bytes for nonces. */
export function randomBytes(n) {
  const out = new Uint8Array(n);
  crypto.getRandomValues(out);
  return out;
}

/** The bytes of a key as the page is given it: base64url (the link's #key=) of the key file's bytes. */
export function keyFromText(s) {
  const b64 = s.replace(/-/g, "+").replace(/_/g, "/");
  const pad = b64 + "===".slice((b64.length + 3) % 4);
  const bin = atob(pad);
  return Uint8Array.from(bin, (c) => c.charCodeAt(0));
}
