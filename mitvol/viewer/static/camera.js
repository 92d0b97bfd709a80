// Camera moves for mitvol view: pure functions on {origin, target, up, fov}.
// The camera orbits about `target`, turning about the world axis `up` (a
// turntable: the horizon stays level). Screen right is forward × up and screen
// up is right × forward, as for Mitsuba's look-at sensors. (An ES module,
// imported by viewer.js.)
const V = {
  add: (a, b) => a.map((x, i) => x + b[i]),
  sub: (a, b) => a.map((x, i) => x - b[i]),
  scale: (a, s) => a.map((x) => x * s),
  dot: (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2],
  cross: (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]],
  norm: (a) => Math.hypot(a[0], a[1], a[2]),
  unit: (a) => V.scale(a, 1 / V.norm(a)),
};

export const Camera = {
  // Keep the view this far (radians) from straight up or down the up axis,
  // where the turntable's azimuth is undefined.
  POLE_MARGIN: 0.02,

  // Drag by (dx, dy) pixels: `perPixel` radians per pixel; right turns the
  // object right, down shows it from above.
  orbit(cam, dx, dy, perPixel) {
    const up = V.unit(cam.up);
    const off = V.sub(cam.origin, cam.target);
    const dist = V.norm(off);
    const height = V.dot(off, up);
    let horizontal = V.sub(off, V.scale(up, height));
    if (V.norm(horizontal) < 1e-9 * dist) horizontal = V.cross(up, [up[1], up[2], up[0]]);
    // Azimuth: rotate the horizontal part about `up` (Rodrigues, h ⟂ up).
    const a = -dx * perPixel;
    const h = V.unit(horizontal);
    const turned = V.add(V.scale(h, Math.cos(a)), V.scale(V.cross(up, h), Math.sin(a)));
    // Polar angle from `up`, clamped away from the poles.
    const polar = Math.acos(Math.max(-1, Math.min(1, height / dist)));
    const p = Math.max(Camera.POLE_MARGIN, Math.min(Math.PI - Camera.POLE_MARGIN, polar - dy * perPixel));
    const next = V.scale(V.add(V.scale(turned, Math.sin(p)), V.scale(up, Math.cos(p))), dist);
    return { ...cam, origin: V.add(cam.target, next) };
  },

  // Drag by (dx, dy) pixels of an image `widthPx` wide: the point under the
  // cursor at the target's depth follows the cursor.
  pan(cam, dx, dy, widthPx) {
    const f = V.sub(cam.target, cam.origin);
    const dist = V.norm(f);
    const right = V.unit(V.cross(f, cam.up));
    const screenUp = V.unit(V.cross(right, f));
    const perPixel = (2 * dist * Math.tan((cam.fov * Math.PI) / 360)) / widthPx;
    const move = V.add(V.scale(right, -dx * perPixel), V.scale(screenUp, dy * perPixel));
    return { ...cam, origin: V.add(cam.origin, move), target: V.add(cam.target, move) };
  },

  // Dolly towards the target by `factor` (< 1: closer), within [minDist, maxDist].
  zoom(cam, factor, minDist, maxDist) {
    const off = V.sub(cam.origin, cam.target);
    const dist = V.norm(off);
    const next = Math.max(minDist, Math.min(maxDist, dist * factor));
    return { ...cam, origin: V.add(cam.target, V.scale(off, next / dist)) };
  },
};
