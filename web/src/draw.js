// Drawing the cartoon's parts on a Canvas 2D context, back to front, as the Python
// client's shaders do (animation_client/faces/shapes.py): a flat part is one path of its
// triangles, filled once in its colour (no seams between its own triangles; every
// triangle is added with the same winding, so the nonzero rule fills their union). A part
// with a gradient gives every triangle the linear gradient its vertex colours make: two
// vertices of each share a colour (a fan's outline edge, a strip's side), so the colour
// changes only with the distance from that edge. An opaque gradient part is first filled
// whole in its middle colour, so the triangles' own anti-aliased edges leave no seams.
// Canvas anti-aliases the outlines, as the client's analytic edges do.

import { COLOURS } from "./cartoon.js";

const css = (c, a = 255) => `rgba(${c[0]}, ${c[1]}, ${c[2]}, ${a / 255})`;
const STYLE = new Map();
function style(c, a) {
  const key = `${c[0]},${c[1]},${c[2]},${a}`;
  let s = STYLE.get(key);
  if (s === undefined) {
    if (STYLE.size > 4096) STYLE.clear();
    STYLE.set(key, (s = css(c, a)));
  }
  return s;
}

function trianglePath(ctx, t, i) {
  const ax = t[i];
  const ay = t[i + 1];
  let bx = t[i + 2];
  let by = t[i + 3];
  let cx = t[i + 4];
  let cy = t[i + 5];
  if ((bx - ax) * (cy - ay) - (by - ay) * (cx - ax) < 0) [bx, by, cx, cy] = [cx, cy, bx, by];
  ctx.moveTo(ax, ay);
  ctx.lineTo(bx, by);
  ctx.lineTo(cx, cy);
  ctx.closePath();
}

/** The foot of the perpendicular from (px, py) on the line through a and b (null: degenerate). */
function foot(px, py, ax, ay, bx, by) {
  const dx = bx - ax;
  const dy = by - ay;
  const n = dx * dx + dy * dy;
  if (n < 1e-12) return null;
  const u = ((px - ax) * dx + (py - ay) * dy) / n;
  const fx = ax + u * dx;
  const fy = ay + u * dy;
  return (px - fx) ** 2 + (py - fy) ** 2 < 1e-6 ? null : [fx, fy];
}

function drawGradient(ctx, p) {
  const t = p.tris;
  const outer = style(p.colour, p.alpha);
  const inner = style(p.inner, p.inner[3]);
  if (p.alpha >= 255 && p.inner[3] >= 255) {
    ctx.beginPath();
    for (let i = 0; i < t.length; i += 6) trianglePath(ctx, t, i);
    ctx.fillStyle = style(p.colour.map((x, k) => Math.round((x + p.inner[k]) / 2)), 255);
    ctx.fill();
  }
  const k = t.length / 6;
  const half = p.edges === "strip" ? k / 2 : k;
  for (let j = 0; j < k; j++) {
    const i = 6 * j;
    // Where the outline colour is (a line through two vertices) and the vertex of the other.
    let f;
    let to;
    let from;
    let end;
    if (p.edges === "strip" && j >= half) {
      // (a0, b1, b0): inner along b1-b0, the outline colour at a0
      f = foot(t[i], t[i + 1], t[i + 2], t[i + 3], t[i + 4], t[i + 5]);
      [to, from, end] = [[t[i], t[i + 1]], inner, outer];
    } else {
      // (a0, a1, b1) or (centre, p, q): the outline colour along the edge 1-2 for a fan, 0-1 for a strip
      if (p.edges === "strip") {
        f = foot(t[i + 4], t[i + 5], t[i], t[i + 1], t[i + 2], t[i + 3]);
        [to, from, end] = [[t[i + 4], t[i + 5]], outer, inner];
      } else {
        f = foot(t[i], t[i + 1], t[i + 2], t[i + 3], t[i + 4], t[i + 5]);
        [to, from, end] = [[t[i], t[i + 1]], outer, inner];
      }
    }
    ctx.beginPath();
    trianglePath(ctx, t, i);
    if (f === null) ctx.fillStyle = from;
    else {
      const g = ctx.createLinearGradient(f[0], f[1], to[0], to[1]);
      g.addColorStop(0, from);
      g.addColorStop(1, end);
      ctx.fillStyle = g;
    }
    ctx.fill();
  }
}

/** Draw `parts` into `ctx`, the face's canvas of `size` px scaled to `scale` device px a unit. */
export function drawParts(ctx, parts, size, scale = 1) {
  ctx.setTransform(scale, 0, 0, scale, 0, 0);
  const sky = ctx.createLinearGradient(0, 0, 0, size);
  sky.addColorStop(0, style(COLOURS.background_top, 255));
  sky.addColorStop(1, style(COLOURS.background, 255));
  ctx.fillStyle = sky;
  ctx.fillRect(0, 0, size, size);
  for (const p of parts) {
    const t = p.tris;
    if (!t.length) continue;
    if (p.inner) {
      drawGradient(ctx, p);
      continue;
    }
    ctx.beginPath();
    for (let i = 0; i < t.length; i += 6) trianglePath(ctx, t, i);
    ctx.fillStyle = style(p.colour, p.alpha ?? 255);
    ctx.fill();
  }
}

/** The held / eased indicator in the top right corner, as the Python client draws it. */
export function drawIndicator(ctx, size, state) {
  if (state !== "holding" && state !== "easing" && state !== "neutral") return;
  ctx.beginPath();
  ctx.arc(size - 22, 22, 10, 0, 2 * Math.PI);
  ctx.fillStyle = state === "holding" ? "rgb(255, 200, 60)" : "rgb(255, 120, 60)";
  ctx.fill();
}
