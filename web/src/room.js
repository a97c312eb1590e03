// A room through the NATS server's WebSocket listener, as the Python viewer
// (animation_client/input/room.py), with the official NATS client: frames on
// facecast.ROOM.f.PERFORMER (unchanged packets, signed under the performer's stream
// key), calibration pushes on .c., requests with a fresh nonce on .q., the roll call on
// .who. A performer gets a place once its calibration is accepted (with a key: proved
// over our nonce), so an intruder publishing into the room gets none; its receiver
// starts at the index the proved reply names, so a late joiner's tags verify however
// long the show has run. Subjects and proofs: protocol/rooms.py, docs/rooms.md.

import { createInbox, Empty, headers, wsconnect } from "@nats-io/nats-core";

import { calibrationProof, randomBytes, roomKey, sameBytes, streamKey } from "./auth.js";
import { ProtocolError } from "./errors.js";
import { decode } from "./packets.js";
import { RoomReceiver, sameId } from "./receiver.js";

const NAME = /^[A-Za-z0-9_-]{1,64}$/;
const REQUEST_TIMEOUT_MS = 2000;
const REPRIME_GAP = 1 << 15;

export function performerOf(subject) {
  const parts = subject.split(".");
  return parts.length === 4 && parts[0] === "facecast" && (parts[2] === "f" || parts[2] === "c") && NAME.test(parts[3]) ? parts[3] : null;
}

function readIndex(h) {
  const text = h ? h.get("Facecast-Index") : "";
  if (!/^[0-9]{1,20}$/.test(text) || BigInt(text) >= 1n << 64n) {
    throw new Error(`calibration message without a valid Facecast-Index header (${JSON.stringify(text.slice(0, 24))})`);
  }
  return Number(text);
}

function hexBytes(s) {
  if (!/^([0-9a-fA-F]{2})*$/.test(s)) return new Uint8Array();
  return Uint8Array.from(s.match(/../g) ?? [], (h) => parseInt(h, 16));
}

export class RoomSource {
  /**
   * `server`: ws://HOST:PORT of the broker's WebSocket listener; `room`, `performer` (null:
   * everyone); `auth`: {user, pass} or {token}; `makePlace(name)` gives the Place of a
   * performer who is accepted (or null when all places are taken).
   */
  constructor({ server, room, performer = null, psk = null, auth = {}, makePlace, say, now }) {
    Object.assign(this, { server, room, performer, psk, auth, makePlace, say, now });
    this.perf = new Map();
    this.nc = null;
    this.stopped = false;
    this.frames = 0;
    this.bytes = 0;
    this.frameBytes = 0;
  }

  where() {
    return `${this.server}/${this.room}${this.performer ? "/" + this.performer : ""}`;
  }

  state(name) {
    let p = this.perf.get(name);
    if (!p) {
      p = { name, sessionId: null, epoch: -1, ready: false, indexSeen: 0, asking: false, askedAt: -1e9, place: null, refused: 0, receiver: new RoomReceiver(this.psk) };
      this.perf.set(name, p);
    }
    return p;
  }

  async start() {
    this.say(`connecting to ${this.where()}`);
    try {
      this.nc = await wsconnect({
        servers: this.server,
        name: `facecast web viewer ${this.room}`,
        reconnect: true,
        maxReconnectAttempts: -1,
        reconnectTimeWait: 500,
        timeout: 5000,
        ...this.auth,
      });
    } catch (e) {
      const text = String(e?.message ?? e);
      const refused = /authoriz|authenticat|permission/i.test(text);
      this.say(
        refused
          ? `cannot join ${this.where()}: the broker refused the credentials (${text}); check the link's user=, password= or token=`
          : `cannot connect to ${this.where()}: ${text}; is the broker's WebSocket listener there?`,
        true,
      );
      return;
    }
    const perf = this.performer ?? "*";
    this.nc.subscribe(`facecast.${this.room}.f.${perf}`, { callback: (err, msg) => err || this.onFrame(msg) });
    this.nc.subscribe(`facecast.${this.room}.c.${perf}`, { callback: (err, msg) => err || this.onPush(msg) });
    await this.nc.flush();
    this.say(`connected to ${this.where()}`);
    this.watch();
    if (this.performer) this.ask(this.performer);
    else for (const name of await this.rollCall(300)) this.ask(name);
  }

  async watch() {
    for await (const s of this.nc.status()) {
      if (s.type === "disconnect") {
        for (const p of this.perf.values()) p.ready = false;
        this.say(`connection to the broker ${this.server} lost; reconnecting every 0.5 s`, true);
      } else if (s.type === "reconnect") {
        this.say(`connected to ${this.where()} again`);
        for (const name of this.perf.keys()) this.ask(name);
      } else if (s.type === "error" && /authoriz|permission/i.test(String(s.error?.message ?? ""))) {
        this.say(`broker ${this.server}: ${s.error.message}`, true);
      }
    }
  }

  async rollCall(ms) {
    const inbox = createInbox();
    const names = new Set();
    const sub = this.nc.subscribe(inbox, {
      callback: (err, msg) => {
        const name = err ? "" : new TextDecoder().decode(msg.data);
        if (NAME.test(name)) names.add(name);
      },
    });
    this.nc.publish(`facecast.${this.room}.who`, Empty, { reply: inbox });
    await new Promise((r) => setTimeout(r, ms));
    sub.unsubscribe();
    return [...names].sort();
  }

  onFrame(msg) {
    const name = performerOf(msg.subject);
    if (name === null) return;
    const p = this.state(name);
    if (p.ignored) return;
    if (!p.ready) {
      if (!p.asking || this.now() - p.askedAt > 1) this.ask(name);
      return;
    }
    if (!p.place) return; // no place for this performer: its frames are not kept
    this.frames += 1;
    this.bytes += msg.data.length;
    this.frameBytes += msg.data.length;
    p.place.frame(msg.data, this.now());
    // Frames that keep failing their tag: the performer started a session we missed.
    const bad = p.receiver.rejected.bad_tag ?? 0;
    if (p.receiver.accepted === p.acceptedSeen && bad - (p.badSeen ?? 0) >= 15 && this.now() - p.askedAt > 1) {
      p.badSeen = bad;
      this.ask(name);
    }
    if (p.receiver.accepted !== p.acceptedSeen) (p.acceptedSeen = p.receiver.accepted), (p.badSeen = bad);
  }

  onPush(msg) {
    const name = performerOf(msg.subject);
    if (name === null) return;
    const p = this.state(name);
    if (this.psk !== null) {
      let sid = null;
      try {
        sid = decode(msg.data).sessionId ?? null;
      } catch {
        sid = null;
      }
      if (!p.ready || !sameId(sid, p.sessionId)) return this.ask(name); // only a proved reply starts a session
    }
    this.accept(p, msg.data, msg.headers, new Uint8Array());
  }

  key(sessionId, name) {
    return roomKey(streamKey(this.psk, sessionId), this.room, name);
  }

  ask(name) {
    const p = this.state(name);
    if (p.asking || this.stopped || !this.nc) return;
    p.asking = true;
    p.askedAt = this.now();
    this.request(p).finally(() => (p.asking = false));
  }

  async request(p) {
    let delay = 250;
    while (!this.stopped && this.nc && !this.nc.isClosed()) {
      const nonce = this.psk !== null ? randomBytes(16) : new Uint8Array();
      let reply;
      try {
        reply = await this.nc.request(`facecast.${this.room}.q.${p.name}`, nonce, { timeout: REQUEST_TIMEOUT_MS });
      } catch {
        this.notice(p, `waiting for performer ${p.name} in room ${this.room}`);
        await new Promise((r) => setTimeout(r, delay));
        delay = Math.min(2000, delay * 2);
        continue;
      }
      if (!reply.data.length) return this.notice(p, `performer ${p.name} is not calibrated yet`);
      if (this.accept(p, reply.data, reply.headers, nonce)) return;
      await new Promise((r) => setTimeout(r, delay));
      delay = Math.min(2000, delay * 2);
    }
  }

  notice(p, text) {
    if (p.place) p.place.notice = text;
    else this.say(text);
  }

  accept(p, data, hdrs, nonce) {
    let cal;
    let index;
    try {
      cal = decode(data);
      if (cal.type !== "calibration") throw new Error(`expected a calibration, got ${cal.type}`);
      index = readIndex(hdrs);
      if (this.psk !== null) {
        if (!nonce.length && !sameId(cal.sessionId, p.sessionId)) throw new Error("a pushed calibration of another session");
        // The performer's key in this room: a reply or a frame relayed under another name,
        // or into another room, does not verify here.
        const want = calibrationProof(this.key(cal.sessionId, p.name), nonce, index, data);
        if (!sameBytes(want, hexBytes(hdrs ? hdrs.get("Facecast-Proof") : ""))) {
          throw new Error("calibration proof is missing or wrong: the message was not signed with this key (wrong #key=, or altered on the way)");
        }
      }
    } catch (e) {
      p.refused += 1;
      const text = `performer ${p.name}: calibration refused: ${e instanceof ProtocolError ? e.message : e.message ?? e}`;
      if (p.place) p.place.refuse("bad_calibration", text);
      else this.say(text, true);
      if (!nonce.length && this.psk !== null) this.ask(p.name);
      return false;
    }
    if (!p.place) {
      p.place = this.makePlace(p.name, p.receiver);
      if (!p.place) {
        p.ignored = true; // no place for it: its frames are not kept, and it is not asked again
        return true;
      }
    }
    if (!sameId(cal.sessionId, p.sessionId) || index > p.indexSeen + REPRIME_GAP) {
      p.receiver.expect(cal.sessionId, index);
      p.sessionId = cal.sessionId;
      p.epoch = -1;
      p.place.startSession(cal.sessionId, this.psk === null ? null : this.key(cal.sessionId, p.name), null);
    } else if (cal.epoch < p.epoch) {
      return true;
    }
    p.indexSeen = Math.max(p.indexSeen, index);
    if (cal.epoch !== p.epoch) {
      p.epoch = cal.epoch;
      p.place.calibration(data, this.now());
    }
    p.ready = true;
    return true;
  }

  close() {
    this.stopped = true;
    if (this.nc) this.nc.close();
  }
}

export { headers };
