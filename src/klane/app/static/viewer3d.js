// A small point-cloud viewer in raw WebGL 1: points coloured by intensity (the palette's lidar ramp, no lane
// colour), lane polylines at road height, orbit (drag; the camera stays above the road), pan (shift/right drag),
// zoom (wheel), reset. Lidar frame: x forward, y left, z up (metres). The canvas fills its box.

export const Viewer3D = (() => {
  const MIN_ELEVATION = 0.05, MAX_ELEVATION = 1.55;  // radians above the target's horizon: never under the road
  const VS_POINTS = `
    attribute vec3 aPos; attribute float aInt;
    uniform mat4 uMvp; uniform float uSize; uniform float uIntMax; uniform vec3 uRamp0; uniform vec3 uRamp1; uniform vec3 uRamp2;
    varying vec3 vCol;
    vec3 ramp(float t) {  // three stops: low -> mid -> high intensity
      t = clamp(t, 0.0, 1.0);
      return t < 0.5 ? mix(uRamp0, uRamp1, 2.0 * t) : mix(uRamp1, uRamp2, 2.0 * t - 1.0);
    }
    void main() {
      gl_Position = uMvp * vec4(aPos, 1.0);
      gl_PointSize = uSize;
      vCol = ramp(sqrt(aInt / uIntMax));
    }`;
  const FS_POINTS = `precision mediump float; varying vec3 vCol; void main() { gl_FragColor = vec4(vCol, 1.0); }`;
  const VS_LINES = `attribute vec3 aPos; uniform mat4 uMvp; void main() { gl_Position = uMvp * vec4(aPos, 1.0); gl_PointSize = 5.0; }`;
  const FS_LINES = `precision mediump float; uniform vec3 uCol; void main() { gl_FragColor = vec4(uCol, 1.0); }`;

  function compile(gl, vs, fs) {
    const prog = gl.createProgram();
    for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
      const sh = gl.createShader(type);
      gl.shaderSource(sh, src); gl.compileShader(sh);
      if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
      gl.attachShader(prog, sh);
    }
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
    return prog;
  }

  // Column-major 4x4 matrices (WebGL's layout).
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
  }
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm(a) { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function lookAt(eye, target, up) {
    const z = norm(sub(eye, target)), x = norm(cross(up, z)), y = cross(z, x);
    return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, eye), -dot(y, eye), -dot(z, eye), 1];
  }
  function mul(a, b) {  // a * b, column-major
    const out = new Array(16).fill(0);
    for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = s;
    }
    return out;
  }

  class Viewer {
    constructor(canvas) {
      this.canvas = canvas; this.gl = null; this.failed = false;
      this.count = 0; this.lanes = []; this.dirty = true; this.frames = 0;
      this.interacting = false; this.dragPoints = 32768; this.idleTimer = null;
      this.ramp = [[0, 0.43, 0.47], [0, 0.92, 0.92], [0.92, 1, 1]];
      this.intensityMax = 1;  // /api/info sets it (setIntensityMax) before the first points
      this.cam = Viewer.startCamera();
    }
    // The WebGL context, made on first use: the page sets it up after its first frame is drawn (a context and
    // its first composite cost ~40 ms of software rendering that the first frame would otherwise wait for).
    ensure() {
      if (this.gl || this.failed) return this.gl;
      const canvas = this.canvas;
      this.gl = canvas.getContext("webgl", { antialias: false, preserveDrawingBuffer: true });
      if (!this.gl) { this.failed = true; return null; }
      const gl = this.gl;
      this.pointProg = compile(gl, VS_POINTS, FS_POINTS);
      this.lineProg = compile(gl, VS_LINES, FS_LINES);
      this.pointBuf = gl.createBuffer();
      this.bindMouse();
      new ResizeObserver(() => { this.dirty = true; }).observe(canvas);
      const loop = () => { if (this.dirty) this.draw(); requestAnimationFrame(loop); };
      requestAnimationFrame(loop);
      return gl;
    }
    static startCamera() { return { target: [18, 0, -1.5], dist: 42, azim: Math.PI, elev: 0.55 }; }
    get ok() { return !!this.ensure(); }
    get started() { return !!this.gl; }
    setRamp(stops) { this.ramp = stops.map(c => c.map(v => v / 255)); this.dirty = true; }
    setIntensityMax(v) { this.intensityMax = v; this.dirty = true; }  // the intensity the ramp's top stands for
    reset() { this.cam = Viewer.startCamera(); this.dirty = true; }
    setPoints(buffer) {  // ArrayBuffer of float32 x, y, z, intensity
      if (!this.ensure()) return;
      const gl = this.gl, a = new Float32Array(buffer.slice(0)), n = a.length / 4;
      // Shuffle the points so that any prefix is a uniform subsample: while the user drags, only a prefix is drawn.
      let seed = 12345;
      for (let i = n - 1; i > 0; i--) {
        seed = (seed * 1103515245 + 12345) >>> 0;
        const j = seed % (i + 1);
        for (let k = 0; k < 4; k++) { const t = a[4 * i + k]; a[4 * i + k] = a[4 * j + k]; a[4 * j + k] = t; }
      }
      gl.bindBuffer(gl.ARRAY_BUFFER, this.pointBuf);
      gl.bufferData(gl.ARRAY_BUFFER, a, gl.STATIC_DRAW);
      this.count = n; this.dirty = true;
    }
    interact() {  // a drag or wheel step: draw a subsample now, everything once the user pauses
      this.interacting = true; this.dirty = true;
      clearTimeout(this.idleTimer);
      this.idleTimer = setTimeout(() => { this.interacting = false; this.dirty = true; }, 150);
    }
    setLanes(lanes) {  // [{colour: [r, g, b] 0..255, points: [[x, y, z], ...], dots: bool}]
      if (!this.ensure()) return;
      const gl = this.gl;
      for (const l of this.lanes) gl.deleteBuffer(l.buf);
      this.lanes = lanes.filter(l => l.points.length > 1).map(l => {
        const buf = gl.createBuffer();
        gl.bindBuffer(gl.ARRAY_BUFFER, buf);
        gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(l.points.flat()), gl.STATIC_DRAW);
        return { buf, n: l.points.length, colour: l.colour.map(c => c / 255) };
      });
      this.dirty = true;
    }
    eye() {
      const c = this.cam, ce = Math.cos(c.elev);
      return [c.target[0] + c.dist * ce * Math.cos(c.azim), c.target[1] + c.dist * ce * Math.sin(c.azim),
              c.target[2] + c.dist * Math.sin(c.elev)];
    }
    draw() {
      const gl = this.gl, cv = this.canvas;
      this.dirty = false; this.frames++;
      const w = cv.clientWidth || cv.width, h = cv.clientHeight || cv.height;
      if (cv.width !== w || cv.height !== h) { cv.width = w; cv.height = h; }
      gl.viewport(0, 0, cv.width, cv.height);
      gl.clearColor(0.04, 0.05, 0.06, 1); gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      const mvp = mul(perspective(50 * Math.PI / 180, cv.width / cv.height, 0.1, 500), lookAt(this.eye(), this.cam.target, [0, 0, 1]));
      if (this.count) {
        gl.useProgram(this.pointProg);
        gl.bindBuffer(gl.ARRAY_BUFFER, this.pointBuf);
        const aPos = gl.getAttribLocation(this.pointProg, "aPos"), aInt = gl.getAttribLocation(this.pointProg, "aInt");
        gl.enableVertexAttribArray(aPos); gl.vertexAttribPointer(aPos, 3, gl.FLOAT, false, 16, 0);
        gl.enableVertexAttribArray(aInt); gl.vertexAttribPointer(aInt, 1, gl.FLOAT, false, 16, 12);
        gl.uniformMatrix4fv(gl.getUniformLocation(this.pointProg, "uMvp"), false, new Float32Array(mvp));
        gl.uniform1f(gl.getUniformLocation(this.pointProg, "uSize"), 2.0);
        gl.uniform1f(gl.getUniformLocation(this.pointProg, "uIntMax"), this.intensityMax);
        this.ramp.forEach((c, i) => gl.uniform3fv(gl.getUniformLocation(this.pointProg, `uRamp${i}`), c));
        gl.drawArrays(gl.POINTS, 0, this.interacting ? Math.min(this.count, this.dragPoints) : this.count);
        gl.disableVertexAttribArray(aInt);
      }
      gl.useProgram(this.lineProg);
      gl.disable(gl.DEPTH_TEST);
      const aPos = gl.getAttribLocation(this.lineProg, "aPos");
      gl.uniformMatrix4fv(gl.getUniformLocation(this.lineProg, "uMvp"), false, new Float32Array(mvp));
      for (const l of this.lanes) {
        gl.bindBuffer(gl.ARRAY_BUFFER, l.buf);
        gl.enableVertexAttribArray(aPos); gl.vertexAttribPointer(aPos, 3, gl.FLOAT, false, 12, 0);
        gl.uniform3fv(gl.getUniformLocation(this.lineProg, "uCol"), l.colour);
        gl.drawArrays(gl.LINE_STRIP, 0, l.n);
        gl.drawArrays(gl.POINTS, 0, l.n);
      }
    }
    orbit(dx, dy) {
      this.cam.azim -= dx * 0.008;
      this.cam.elev = Math.min(MAX_ELEVATION, Math.max(MIN_ELEVATION, this.cam.elev + dy * 0.008));
      this.interact();
    }
    pan(dx, dy) {
      const eye = this.eye(), f = norm(sub(this.cam.target, eye)), r = norm(cross(f, [0, 0, 1])), u = cross(r, f);
      const s = this.cam.dist * 0.0015;
      for (let i = 0; i < 3; i++) this.cam.target[i] += (-dx * r[i] + dy * u[i]) * s;
      this.cam.target[2] = Math.min(Math.max(this.cam.target[2], -3), 3);  // panning keeps the view near the road
      this.interact();
    }
    zoom(delta) { this.cam.dist = Math.min(300, Math.max(2, this.cam.dist * Math.exp(delta * 0.001))); this.interact(); }
    bindMouse() {
      const cv = this.canvas;
      let last = null, panning = false;
      cv.addEventListener("contextmenu", e => e.preventDefault());
      cv.addEventListener("mousedown", e => { last = [e.clientX, e.clientY]; panning = e.button === 2 || e.shiftKey; e.preventDefault(); });
      window.addEventListener("mouseup", () => { last = null; });
      window.addEventListener("mousemove", e => {
        if (!last) return;
        const dx = e.clientX - last[0], dy = e.clientY - last[1];
        last = [e.clientX, e.clientY];
        if (panning) this.pan(dx, dy); else this.orbit(dx, dy);
      });
      cv.addEventListener("wheel", e => { this.zoom(e.deltaY); e.preventDefault(); }, { passive: false });
    }
  }
  return { Viewer, mul, perspective, lookAt };
})();
