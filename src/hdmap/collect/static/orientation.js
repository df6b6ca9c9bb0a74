// Pure helpers of the collector (no DOM): the browser's orientation readings as the bundle's
// quat_enu_from_body (docs/conventions.md), estimated intrinsics, and times as Unix ns.
// The W3C device frame is Android's (x right, y up the screen, z out of it) and the W3C
// earth frame is ENU, so both AbsoluteOrientationSensor's quaternion and the Euler angles of
// deviceorientation(absolute) (R = Rz(alpha) Rx(beta) Ry(gamma)) are enu_from_body.
"use strict";
(function (root) {
  const RAD = Math.PI / 180;

  function qmul(a, b) {  // Hamilton product, (w, x, y, z)
    return [
      a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
      a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
      a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
      a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ];
  }

  function normalised(q) {
    const n = Math.hypot(q[0], q[1], q[2], q[3]);
    if (!(n > 0)) return null;
    // one hemisphere (w >= 0) so neighbouring rows read alike
    const s = q[0] < 0 ? -1 / n : 1 / n;
    return [q[0] * s, q[1] * s, q[2] * s, q[3] * s];
  }

  // deviceorientation(absolute) alpha, beta, gamma in degrees -> enu_from_body (w, x, y, z)
  function quatFromEuler(alphaDeg, betaDeg, gammaDeg) {
    const h = (d) => d * RAD / 2;
    const qz = [Math.cos(h(alphaDeg)), 0, 0, Math.sin(h(alphaDeg))];
    const qx = [Math.cos(h(betaDeg)), Math.sin(h(betaDeg)), 0, 0];
    const qy = [Math.cos(h(gammaDeg)), 0, Math.sin(h(gammaDeg)), 0];
    return normalised(qmul(qmul(qz, qx), qy));
  }

  // AbsoluteOrientationSensor.quaternion is [x, y, z, w], device -> ENU
  function quatFromSensor(xyzw) {
    return normalised([xyzw[3], xyzw[0], xyzw[1], xyzw[2]]);
  }

  // iOS: webkitCompassHeading is clockwise from magnetic north; alpha counts anticlockwise
  function alphaFromCompass(headingDeg) {
    return ((360 - headingDeg) % 360 + 360) % 360;
  }

  // pinhole intrinsics of a width x height frame whose long side spans fovDeg (an estimate)
  function intrinsics(width, height, fovDeg) {
    const f = (Math.max(width, height) / 2) / Math.tan(fovDeg * RAD / 2);
    const r = (x) => Math.round(x * 1000) / 1000;
    return {width: width, height: height, fx: r(f), fy: r(f), cx: width / 2, cy: height / 2,
            distortion: {model: "none", coefficients: []}};
  }

  // milliseconds since the epoch (performance.timeOrigin + a DOMHighResTimeStamp) -> the
  // decimal string of integer nanoseconds (microsecond resolution keeps it within 2^53)
  function nsFromMs(ms) {
    return String(Math.round(ms * 1000)) + "000";
  }

  // mount from the screen's orientation angle (0, 90, 180, 270 degrees anticlockwise)
  function mountFromScreenAngle(angle) {
    if (angle === 90) return "landscape_top_left";
    if (angle === 270 || angle === -90) return "landscape_top_right";
    return "portrait";
  }

  root.hdmapOrientation = {qmul, quatFromEuler, quatFromSensor, alphaFromCompass, intrinsics,
                           nsFromMs, mountFromScreenAngle};
})(typeof self !== "undefined" ? self : this);
