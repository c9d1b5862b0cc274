// Map, robot and laser drawing on a 2-D canvas, shared by the map editor and the teaching
// demo (the lab page's live scene is viser's). An ES module, no build step.
//
// Coordinates: world metres, x east and y north; `toPx(x, y)` maps them to canvas pixels
// (y down). Angles are radians counter-clockwise from +x, in the world frame.

export const LASER_FILL = "rgba(235, 90, 60, 0.13)";
export const LASER_LINE = "rgba(235, 90, 60, 0.75)";
export const LASER_HIT = "#eb5a3c";
export const ROBOT_FILL = "#1e5ac8";

// One pixel per cell, row 0 (the map's bottom) at the image's last row, as a canvas to
// drawImage under `toPx`; `paint(r0, c0, r1, c1)` repaints a block after an edit.
export function gridImage(rows, cols, colourOf) {
  const img = document.createElement("canvas");
  img.width = cols;
  img.height = rows;
  const data = img.getContext("2d").createImageData(cols, rows);
  const paint = (cells, r0, c0, r1, c1) => {
    const d = data.data;
    for (let r = r0; r <= r1; r++) {
      const y = rows - 1 - r;
      for (let c = c0; c <= c1; c++) {
        const rgb = colourOf(cells[r * cols + c]);
        const k = (y * cols + c) * 4;
        d[k] = rgb[0];
        d[k + 1] = rgb[1];
        d[k + 2] = rgb[2];
        d[k + 3] = 255;
      }
    }
    img.getContext("2d").putImageData(data, 0, 0, c0, rows - 1 - r1, c1 - c0 + 1, r1 - r0 + 1);
  };
  return { img, paint };
}

// The laser fan from (x, y): beam i at world angle angles[i] (radians), length ranges[i] m.
// Options: every (draw every n-th beam as a ray; 0: none), hits (a dot where a beam ended
// before maxRange), fill / line colours.
export function drawLaserFan(ctx, toPx, x, y, ranges, angles, opts = {}) {
  const { every = 0, hits = false, maxRange = Infinity, fill = LASER_FILL, line = LASER_LINE } = opts;
  const [px, py] = toPx(x, y);
  const end = (i) => toPx(x + ranges[i] * Math.cos(angles[i]), y + ranges[i] * Math.sin(angles[i]));
  ctx.save();
  ctx.beginPath();
  ctx.moveTo(px, py);
  for (let i = 0; i < ranges.length; i++) ctx.lineTo(...end(i));
  ctx.closePath();
  ctx.fillStyle = fill;
  ctx.fill();
  ctx.strokeStyle = line;
  ctx.lineWidth = 1;
  if (every > 0) {
    for (let i = 0; i < ranges.length; i += every) {
      ctx.beginPath();
      ctx.moveTo(px, py);
      ctx.lineTo(...end(i));
      ctx.stroke();
    }
  } else {
    ctx.stroke();
  }
  if (hits) {
    ctx.fillStyle = LASER_HIT;
    for (let i = 0; i < ranges.length; i++) {
      if (ranges[i] >= maxRange) continue;
      const [qx, qy] = end(i);
      ctx.fillRect(qx - 1.5, qy - 1.5, 3, 3);
    }
  }
  ctx.restore();
}

// The robot: a disc of radiusPx at (x, y) and a heading tick `tick` times its radius long.
export function drawRobot(ctx, toPx, x, y, theta, radiusPx, opts = {}) {
  const { fill = ROBOT_FILL, stroke = "#fff", width = 2, tick = 1.6 } = opts;
  const [px, py] = toPx(x, y);
  ctx.save();
  ctx.fillStyle = fill;
  ctx.strokeStyle = stroke;
  ctx.lineWidth = width;
  ctx.beginPath();
  ctx.arc(px, py, radiusPx, 0, 2 * Math.PI);
  ctx.fill();
  ctx.stroke();
  ctx.beginPath();
  ctx.moveTo(px, py);
  ctx.lineTo(px + radiusPx * tick * Math.cos(theta), py - radiusPx * tick * Math.sin(theta));
  ctx.stroke();
  ctx.restore();
}
