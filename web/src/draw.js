// Drawing the cartoon's parts on a Canvas 2D context: each part is one path of its
// triangles, filled once in its colour, back to front. Canvas anti-aliases the edges,
// and a part filled as one path shows no seams between its own triangles. Every
// triangle is added with the same winding, so the nonzero rule fills their union
// (two overlapping triangles of opposite windings would otherwise cancel).

import { COLOURS } from "./cartoon.js";

const css = (rgb) => `rgb(${rgb[0]}, ${rgb[1]}, ${rgb[2]})`;
const STYLE = new Map();
function style(rgb) {
  let s = STYLE.get(rgb);
  if (s === undefined) STYLE.set(rgb, (s = css(rgb)));
  return s;
}

/** Draw `parts` into `ctx`, the face's canvas of `size` px scaled to `scale` device px a unit. */
export function drawParts(ctx, parts, size, scale = 1) {
  ctx.setTransform(scale, 0, 0, scale, 0, 0);
  ctx.fillStyle = style(COLOURS.background);
  ctx.fillRect(0, 0, size, size);
  for (const p of parts) {
    const t = p.tris;
    if (!t.length) continue;
    ctx.beginPath();
    for (let i = 0; i < t.length; i += 6) {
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
    ctx.fillStyle = style(p.colour);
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
