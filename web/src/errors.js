// The one error family of the protocol in the browser, as protocol/errors.py: every
// failure to decode bytes is a ProtocolError with a short stable `reason` (the same
// keys the Python side counts by) and a one-line message naming the value.

const SHORT = 80;

/** A bounded, printable rendering of a peer-supplied value for messages. */
export function shorten(value, limit = SHORT) {
  let text;
  if (value instanceof Uint8Array) {
    const head = Array.from(value.subarray(0, limit), (b) => b.toString(16).padStart(2, "0")).join("");
    text = `0x${head}${value.length > limit ? ` (${value.length} bytes)` : ""}`;
  } else if (typeof value === "string") {
    text = JSON.stringify(value.length > limit ? value.slice(0, limit) : value);
  } else {
    try {
      text = typeof value === "bigint" ? value.toString() : JSON.stringify(value, (_, v) =>
        typeof v === "bigint" ? v.toString() : v instanceof Map ? Object.fromEntries(v) : v?.value ?? v);
    } catch {
      text = `<${typeof value}>`;
    }
    if (text === undefined) text = String(value);
  }
  text = Array.from(text, (c) => (c < " " || c === "\x7f" ? "?" : c)).join("");
  return text.length > limit ? text.slice(0, limit - 3) + "..." : text;
}

export class ProtocolError extends Error {
  get reason() {
    return "protocol";
  }
}

export class BadMagic extends ProtocolError {
  constructor(value) {
    super(`bad magic ${shorten(value)}: expected 0xfc (not a facecast packet)`);
    this.value = value;
  }
  get reason() {
    return "bad_magic";
  }
}

export class UnsupportedVersion extends ProtocolError {
  constructor(value, supported) {
    super(`unsupported protocol version ${value}: this side speaks ${supported.join(", ")}; upgrade the older peer`);
    this.value = value;
  }
  get reason() {
    return "bad_version";
  }
}

export class UnknownPacketType extends ProtocolError {
  constructor(value) {
    super(`unknown packet type 0x${value.toString(16).padStart(2, "0")}`);
    this.value = value;
  }
  get reason() {
    return "bad_type";
  }
}

export class Truncated extends ProtocolError {
  constructor(what, needed, got) {
    super(`truncated ${what}: needs ${needed} bytes, got ${got}`);
    Object.assign(this, { what, needed, got });
  }
  get reason() {
    return "truncated";
  }
}

export class TrailingBytes extends ProtocolError {
  constructor(what, extra) {
    super(`${extra} trailing byte(s) after ${what}`);
    Object.assign(this, { what, extra });
  }
  get reason() {
    return "trailing";
  }
}

export class FieldOutOfRange extends ProtocolError {
  constructor(field, value, allowed) {
    super(`field ${field} = ${shorten(value)} out of range: ${allowed}`);
    Object.assign(this, { field, value, allowed });
  }
  get reason() {
    return "out_of_range";
  }
}

export class MalformedBody extends ProtocolError {
  constructor(what, detail) {
    super(`malformed ${what}: ${String(detail).slice(0, 200)}`);
    Object.assign(this, { what, detail });
  }
  get reason() {
    return "malformed_body";
  }
}

export class BadTag extends ProtocolError {
  constructor(index) {
    super(`authentication tag of frame ${index} does not verify (wrong key or forged)`);
    this.value = index;
  }
  get reason() {
    return "bad_tag";
  }
}

export class MissingTag extends ProtocolError {
  constructor(index) {
    super(`frame ${index} carries no authentication tag but the session requires one`);
    this.value = index;
  }
  get reason() {
    return "missing_tag";
  }
}

export class Replay extends ProtocolError {
  constructor(index) {
    super(`frame with sequence index ${index} was already accepted (replay)`);
    this.value = index;
  }
  get reason() {
    return "replay";
  }
}

export class StaleFrame extends ProtocolError {
  constructor(index, newest) {
    super(`frame ${index} is older than the newest accepted frame ${newest}`);
    Object.assign(this, { value: index, newest });
  }
  get reason() {
    return "stale";
  }
}

export class NotAFrame extends ProtocolError {
  constructor(kind) {
    super(`expected a frame packet, got ${kind}`);
    this.value = kind;
  }
  get reason() {
    return "not_frame";
  }
}

export class ImplausibleJump extends ProtocolError {
  constructor(index, newest) {
    super(
      `frame ${index} is ${index - newest} frames past the newest accepted frame ${newest}: ` +
        "held until the frames after it confirm the jump",
    );
    Object.assign(this, { value: index, newest });
  }
  get reason() {
    return "jump";
  }
}
