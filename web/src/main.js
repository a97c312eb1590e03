// The page: reads what to watch from the link's fragment (never sent to any server),
// opens the direct session or the room, and draws every place at the display's rate.
//
//   http://HOST:PORT/                        the daemon that serves the page (serve --web)
//   ...#key=BASE64URL                        with the daemon's pre-shared key
//   ...#broker=ws://HOST:PORT&room=show[&performer=alice][&user=U&password=P | &token=T][&key=...]
//
// tracker-server web-link prints these links. `window.facecast` holds the figures the
// tests and benchmarks read (frames applied, refusals, frames drawn, frame rate).

import { keyFromText } from "./auth.js";
import { CartoonFace, PRESETS } from "./cartoon.js";
import { DirectSource } from "./direct.js";
import { drawParts } from "./draw.js";
import { HeadMotion } from "./head.js";
import { Place, wallMs } from "./place.js";
import { RoomSource } from "./room.js";

const MAX_PLACES = 8;
const params = new URLSearchParams(location.hash.slice(1));
const $ = (id) => document.getElementById(id);
const now = () => performance.now() / 1000;

const lines = [];
function say(text, bad = false) {
  const el = $("state");
  el.textContent = text;
  el.className = bad ? "bad" : "";
  lines.push([wallMs(), text]);
  if (lines.length > 200) lines.shift();
}

const notices = [];
function onNotice(place, reason, message) {
  notices.push({ place: place.name, reason, message, at: wallMs() });
  if (notices.length > 200) notices.shift();
}

function seeded(seed) {
  // A small deterministic generator for the blinks, when the link asks for one (tests).
  let s = seed >>> 0 || 1;
  return () => ((s = (Math.imul(s, 1664525) + 1013904223) >>> 0) / 4294967296);
}

const places = [];
const preset = PRESETS[params.get("preset")] ? params.get("preset") : "standard";
const noBlink = params.has("noblink");
const scale = Math.min(2, window.devicePixelRatio || 1);

function makePlace(name, receiver = null) {
  if (places.length >= MAX_PLACES) {
    say(`performer ${name} joined the room but all ${MAX_PLACES} places are taken`, true);
    return null;
  }
  const box = document.createElement("figure");
  const canvas = document.createElement("canvas");
  const size = PRESETS[preset].size;
  canvas.width = canvas.height = size * scale;
  canvas.dataset.performer = name || "";
  const caption = document.createElement("figcaption");
  const title = document.createElement("b");
  title.textContent = name || "";
  const note = document.createElement("span");
  note.className = "notice";
  caption.append(title, note);
  box.append(canvas, caption);
  $("faces").append(box);
  const place = new Place(name, {
    psk,
    receiver,
    preset,
    random: noBlink ? () => 0 : params.has("seed") ? seeded(Number(params.get("seed"))) : Math.random,
    canvas,
    onNotice,
  });
  if (noBlink) place.face.blinker.after = () => Infinity;
  place.measure = params.has("measure");
  place.ctx = canvas.getContext("2d", { alpha: false });
  place.note = note;
  places.push(place);
  return place;
}

let psk = null;
let source = null;
try {
  if (params.has("key")) psk = keyFromText(params.get("key"));
  if (psk !== null && !psk.length) throw new Error("empty");
} catch {
  psk = undefined;
  say("the link's key= is not a key (base64url of the key file's bytes): ask for the link again (tracker-server web-link)", true);
}

if (psk !== undefined) {
  if (params.has("broker")) {
    const room = params.get("room") ?? "";
    const performer = params.get("performer");
    if (!/^[A-Za-z0-9_-]{1,64}$/.test(room) || (performer !== null && !/^[A-Za-z0-9_-]{1,64}$/.test(performer))) {
      say("the link names no valid room= (and performer=): 1 to 64 letters, digits, - or _", true);
    } else {
      const auth = {};
      if (params.has("user")) Object.assign(auth, { user: params.get("user"), pass: params.get("password") ?? "" });
      else if (params.has("token")) auth.token = params.get("token");
      source = new RoomSource({ server: params.get("broker"), room, performer, psk, auth, makePlace, say, now });
      source.start();
    }
  } else if (location.protocol === "file:") {
    say("nothing to watch: open the page from a daemon (tracker-server serve --web) or give a room (#broker=...&room=...)", true);
  } else {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    const place = makePlace("");
    source = new DirectSource(`${scheme}//${location.host}/stream`, psk, place, { say, now });
    source.start();
  }
}

// ------------------------------------------------------------------ the display loop

const frameTimes = [];
const drawMs = []; // script time of each display frame (sampling, geometry, drawing)
let frozen = false;

function tick() {
  requestAnimationFrame(tick);
  if (frozen) return;
  const t = now();
  frameTimes.push(t);
  while (frameTimes.length && frameTimes[0] < t - 1) frameTimes.shift();
  const t0 = performance.now();
  for (const p of places) {
    p.draw(t, p.ctx, scale);
    const text = p.notice || (source && source.tracker ? `tracker: ${source.tracker}` : "");
    if (p.note.textContent !== text) {
      p.note.textContent = text;
      p.note.className = p.notice ? "notice" : "info";
    }
  }
  drawMs.push(performance.now() - t0);
  if (drawMs.length > 2000) drawMs.splice(0, 1000);
  const s = $("stats");
  const applied = places.reduce((a, p) => a + p.applied, 0);
  const text = `${frameTimes.length} fps · ${applied} frames`;
  if (s.textContent !== text && frameTimes.length % 15 === 0) s.textContent = text;
}
requestAnimationFrame(tick);

window.facecast = {
  places,
  notices,
  lines,
  get source() {
    return source;
  },
  fps: () => frameTimes.length,
  /** Script milliseconds of each display frame since the last call. */
  takeDrawMs: () => drawMs.splice(0),
  stats: () => ({
    fps: frameTimes.length,
    state: $("state").textContent,
    places: places.map((p) => ({
      name: p.name,
      applied: p.applied,
      calibrations: p.calibrations,
      dropped: { ...p.dropped, ...p.receiver.rejected },
      accepted: p.receiver.accepted,
      lost: p.receiver.lost,
      notice: p.notice,
      state: p.lastState,
      index: p.lastSample ? p.lastSample.index : null,
      params: p.lastSample ? Array.from(p.lastSample.params.slice(0, 28), (x) => (Number.isNaN(x) ? null : x)) : null,
    })),
    received: source ? source.received ?? source.frames : 0,
    bytes: source ? source.bytes : 0,
    frames: source ? source.frames : 0,
    frameBytes: source ? source.frameBytes : 0,
  }),
  /** [index, capture us, drawn wall ms] of each frame's first display, per place; emptied. */
  takeDrawn: () => places.map((p) => p.drawn.splice(0)),
  /** Stop the loop and draw one frame as given (the face comparison tests). */
  still(markerParams, poseRowsIn = null, eyes = null, at = 0) {
    frozen = true;
    const p = places[0] ?? makePlace("");
    const face = new CartoonFace(PRESETS[preset], { random: () => 0 });
    face.blinker.after = () => Infinity;
    const parts = face.frame(markerParams, at, new HeadMotion().update(poseRowsIn, at), eyes);
    drawParts(p.ctx, parts, PRESETS[preset].size, scale);
    return parts.map((q) => ({ name: q.name, colour: q.colour, tris: Array.from(q.tris) }));
  },
};
