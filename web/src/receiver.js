// The receiving side's frame rules in the browser, as protocol/receiver.py: decode,
// extend the sequence number, verify the tag (with a key), refuse replays and anything
// older than the newest accepted frame, hold implausible jumps until two frames
// confirm them, unwrap the capture time. Every refusal is a ProtocolError, counted
// by its reason.

import { ReplayWindow, SequenceExtender, streamKey, verifyFrame } from "./auth.js";
import { ImplausibleJump, NotAFrame, ProtocolError, Replay, StaleFrame } from "./errors.js";
import { decode, EPOCH_MOD, TIME_MOD } from "./packets.js";

export const MAX_GAP = 64;
const CONFIRM = 2;
const CONFIRM_GAP = 4;

/** The integer nearest `reference` whose residue mod `modulus` is `value`. */
export function unwrap(value, reference, modulus) {
  let d = (((value - reference) % modulus) + modulus) % modulus;
  if (d >= modulus / 2) d -= modulus;
  return reference + d;
}

export class FrameReceiver {
  constructor(psk = null) {
    this.psk = psk;
    this.key = null;
    this.sessionId = null;
    this.calibration = null;
    this.floor = null;
    this.ext = new SequenceExtender();
    this.window = new ReplayWindow();
    this.jump = null;
    this.lastT = null;
    this.anchored = false;
    this.accepted = 0;
    this.lost = 0;
    this.rejected = {};
  }

  /** A new session: new sequence space and (with a key) frame key; `firstIndex` from WELCOME. */
  setSession(sessionId, { key = null, firstIndex = null, version = 2 } = {}) {
    this.sessionId = sessionId;
    this.key = this.psk === null ? null : key ?? streamKey(this.psk, sessionId, version);
    this.floor = firstIndex;
    this.ext = new SequenceExtender(firstIndex ? firstIndex - 1 : null);
    this.window = new ReplayWindow();
    this.jump = null;
    const cal = this.calibration;
    this.lastT = cal && sameId(cal.sessionId, sessionId) ? cal.t0 : null;
    this.anchored = this.lastT !== null;
  }

  setCalibration(cal) {
    if (!sameId(cal.sessionId, this.sessionId)) this.setSession(cal.sessionId, { version: cal.version });
    this.calibration = cal;
    if (cal.t0 !== null && !this.anchored) {
      this.lastT = this.lastT === null ? cal.t0 : unwrap(this.lastT, cal.t0, TIME_MOD);
      this.anchored = true;
    }
  }

  /** Decode, check and accept one packet's bytes; throws a ProtocolError (counted) if refused. */
  receive(data) {
    try {
      return this._receive(data);
    } catch (e) {
      if (e instanceof ProtocolError) this.rejected[e.reason] = (this.rejected[e.reason] ?? 0) + 1;
      throw e;
    }
  }

  _plausible(index, ref) {
    if (index - ref <= MAX_GAP) return true;
    const held = this.jump;
    if (held !== null && index - held[0] > 0 && index - held[0] <= CONFIRM_GAP) {
      if (held[1] >= CONFIRM) {
        this.jump = null;
        return true;
      }
      this.jump = [index, held[1] + 1];
    } else {
      this.jump = [index, 1];
    }
    return false;
  }

  _receive(data) {
    const packet = decode(data);
    if (packet.type !== "frame") throw new NotAFrame(packet.type);
    const index = this.ext.estimate(packet.seq);
    if (this.psk !== null) {
      if (this.key === null) throw new NotAFrame("an authenticated frame before any calibration");
      verifyFrame(this.key, index, data, packet);
    }
    const newest = this.window.highest;
    if (newest >= 0 && index <= newest) {
      if (this.window.seen(index)) throw new Replay(index);
      throw new StaleFrame(index, newest);
    }
    const floor = this.floor;
    if (floor !== null && index < floor) throw new StaleFrame(index, floor - 1);
    const ref = newest >= 0 ? newest : floor === null ? null : floor - 1;
    if (ref !== null && !this._plausible(index, ref)) throw new ImplausibleJump(index, ref);
    this.window.accept(index);
    this.ext.commit(index);
    const lost = newest >= 0 ? index - newest - 1 : 0;
    this.lost += lost;
    this.accepted += 1;
    const t = this.lastT === null ? packet.t_us : unwrap(packet.t_us, this.lastT, TIME_MOD);
    this.lastT = t;
    const cal = this.calibration;
    const calibrated = cal !== null && cal.epoch % EPOCH_MOD === packet.epoch;
    return { packet, index, t_us: t, calibrated, lost, anchored: this.anchored };
  }
}

/** A receiver that starts a session at the index a (proved) room calibration named. */
export class RoomReceiver extends FrameReceiver {
  constructor(psk = null) {
    super(psk);
    this.expected = null;
  }
  expect(sessionId, index) {
    this.expected = [sessionId, index];
  }
  setSession(sessionId, opts = {}) {
    const exp = this.expected;
    let firstIndex = opts.firstIndex ?? null;
    if (firstIndex === null && exp !== null && sameId(exp[0], sessionId) && exp[1] > 0) firstIndex = exp[1];
    super.setSession(sessionId, { ...opts, firstIndex });
  }
}

export function sameId(a, b) {
  if (!a || !b || a.length !== b.length) return false;
  for (let i = 0; i < a.length; i++) if (a[i] !== b[i]) return false;
  return true;
}
