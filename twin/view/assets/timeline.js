// The timeline under the meshcat scene of the four-bar twin: play / pause, a slider with the
// time in s, speed x0.1 / x0.25 / x1, loop, event markers that jump to the event, the legend and
// the residual colour bar.  One player for both pages:
//  * "replay" (an exported HTML file): every frame is in the page (config.frames);
//  * "live" (the live view's page): frames arrive as "twin_frame" commands on meshcat's
//    websocket and the newest config.recent_s seconds are kept, so the slider scrubs the recent
//    past; at the newest frame the view follows the run.
// A frame is {t: s, rgb: [r, g, b] of the twin's tubes, bodies: {name: [x, y, angle, stretch,
// ...] per node}} (twin.view.timeline): the pose of every scene node in its body's frame, so the
// page computes nothing but applies what Python drew.
(function () {
  "use strict";

  function byId(id) { return document.getElementById(id); }

  function lastAtOrBefore(frames, t) {
    let lo = 0, hi = frames.length - 1;
    if (hi < 0 || t < frames[0].t) { return 0; }
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (frames[mid].t <= t) { lo = mid; } else { hi = mid - 1; }
    }
    return lo;
  }

  class Player {
    constructor(viewer, config) {
      this.viewer = viewer;
      this.live = config.mode === "live";
      this.recentS = config.recent_s || 30.0;
      this.frames = [];
      this.bodies = {};
      this.objects = {};
      this.events = [];
      this.t = 0.0;
      this.playing = true;
      this.following = this.live;
      this.speed = 1.0;
      this.shown = -1;
      this.shownRgb = "";
      this.lastWallS = null;
      this.ui = {
        play: byId("twin-play"), slider: byId("twin-slider"), time: byId("twin-time"),
        speed: byId("twin-speed"), loop: byId("twin-loop"), live: byId("twin-live"),
        marks: byId("twin-marks"), legend: byId("twin-legend"), colourbar: byId("twin-colourbar"),
      };
      this.ui.loop.checked = !this.live;
      this.ui.live.hidden = !this.live;
      this.ui.play.addEventListener("click", () => this.toggle());
      this.ui.slider.addEventListener("input", () => this.scrub(parseFloat(this.ui.slider.value)));
      this.ui.speed.addEventListener("change", () => { this.speed = parseFloat(this.ui.speed.value); });
      this.ui.live.addEventListener("click", () => this.followLive());
      if (config.bodies) { this.setBodies(config.bodies, config.legend); }
      (config.frames || []).forEach((f) => this.frames.push(f));
      (config.events || []).forEach((e) => this.events.push(e));
      if (this.frames.length) { this.t = this.frames[0].t; }
      this.layout();
    }

    // --- what the page is told ------------------------------------------------------------
    setBodies(bodies, legend) {
      this.bodies = bodies;
      this.objects = {};
      this.shown = -1;
      this.shownRgb = "";
      if (legend) { this.setLegend(legend); }
    }

    setLegend(legend) {
      const lines = [`deflection \u00d7${legend.magnification}`];
      lines.push(`solid: ${legend.solid}`);
      if (legend.ghost) { lines.push(`ghost: ${legend.ghost}`); }
      this.ui.legend.querySelector(".twin-legend-lines").textContent = lines.join("\n");
      this.ui.colourbar.hidden = !legend.colour_bar;
    }

    addFrame(frame) {
      const n = this.frames.length;
      if (n && frame.t < this.frames[n - 1].t) { this.frames.length = 0; this.events.length = 0; }
      this.frames.push(frame);
      const oldest = frame.t - this.recentS;
      let drop = 0;
      while (drop < this.frames.length - 1 && this.frames[drop].t < oldest) { drop += 1; }
      if (drop) {
        this.frames.splice(0, drop);
        this.shown = Math.max(-1, this.shown - drop);
        this.events = this.events.filter((e) => e.t >= this.frames[0].t);
      }
      if (this.following) { this.t = frame.t; }
      this.layout();
    }

    addEvent(event) { this.events.push(event); this.layout(); }

    // --- controls -------------------------------------------------------------------------
    get start() { return this.frames.length ? this.frames[0].t : 0.0; }
    get end() { return this.frames.length ? this.frames[this.frames.length - 1].t : 0.0; }

    toggle() {
      this.playing = !this.playing;
      if (!this.playing) { this.following = false; }
      if (this.playing && !this.live && this.t >= this.end) { this.t = this.start; }
      this.layout();
    }

    scrub(t) {
      this.playing = false;
      this.following = false;
      this.seek(t);
    }

    seek(t) {
      this.t = Math.min(Math.max(t, this.start), this.end);
      this.show();
      this.layout();
    }

    followLive() {
      this.following = true;
      this.playing = true;
      this.t = this.end;
      this.layout();
    }

    // --- the clock: called by meshcat's render loop just before it renders -----------------
    tick(ms) {
      const wallS = ms / 1000.0;
      const dt = this.lastWallS === null ? 0.0 : Math.min(wallS - this.lastWallS, 1.0);
      this.lastWallS = wallS;
      if (this.playing && !this.following && this.frames.length) {
        this.t += dt * this.speed;
        if (this.t > this.end) {
          if (this.ui.loop.checked) { this.t = this.start; }
          else if (this.live) { this.following = true; this.t = this.end; }
          else { this.t = this.end; this.playing = false; }
        }
        this.layout();
      }
      this.show();
    }

    // --- drawing --------------------------------------------------------------------------
    nodes(name) {
      if (!this.objects[name]) {
        const tree = this.viewer.scene_tree;
        this.objects[name] = this.bodies[name].paths.map((p) => tree.find(p.split("/")).object);
      }
      return this.objects[name];
    }

    show() {
      if (!this.frames.length) { return; }
      const i = lastAtOrBefore(this.frames, this.t);
      if (i === this.shown) { return; }
      const frame = this.frames[i];
      for (const name of Object.keys(frame.bodies)) {
        if (!this.bodies[name]) { continue; }
        const v = frame.bodies[name], objs = this.nodes(name);
        for (let k = 0; k < objs.length; k++) {
          const o = objs[k], a = v[4 * k + 2] / 2.0;
          o.position.set(v[4 * k], v[4 * k + 1], 0.0);
          o.quaternion.set(0.0, 0.0, Math.sin(a), Math.cos(a));
          o.scale.set(1.0, v[4 * k + 3], 1.0);
        }
      }
      const rgb = frame.rgb ? frame.rgb.join(",") : "";
      if (rgb && rgb !== this.shownRgb && this.bodies.twin) {
        const tree = this.viewer.scene_tree, n = this.bodies.twin.coloured;
        this.bodies.twin.paths.slice(0, n).forEach((p) => {
          const mesh = tree.find(p.split("/").concat(["<object>"])).object;
          if (mesh.material) { mesh.material.color.setRGB(frame.rgb[0], frame.rgb[1], frame.rgb[2]); }
        });
        this.shownRgb = rgb;
      }
      this.shown = i;
      this.viewer.set_dirty();
    }

    layout() {
      const s = this.ui.slider, start = this.start, end = this.end;
      s.min = start.toFixed(3);
      s.max = Math.max(end, start + 1e-3).toFixed(3);
      s.value = this.t.toFixed(3);
      this.ui.play.textContent = this.playing ? "\u275a\u275a pause" : "\u25b6 play";
      const where = this.following ? " (live)"
        : this.live ? ` (${(this.t - end).toFixed(3)} s from live)` : "";
      this.ui.time.textContent = `t = ${this.t.toFixed(3)} s / ${end.toFixed(3)} s${where}`;
      this.ui.live.classList.toggle("twin-on", this.following);
      const span = Math.max(end - start, 1e-9), marks = this.ui.marks;
      marks.textContent = "";
      for (const e of this.events) {
        if (e.t < start || e.t > end) { continue; }
        const b = document.createElement("button");
        b.className = "twin-mark";
        b.title = `${e.label} (t = ${e.t.toFixed(3)} s)`;
        b.style.left = `calc(var(--twin-thumb) / 2 + ${(e.t - start) / span} * (100% - var(--twin-thumb)))`;
        b.addEventListener("click", () => this.scrub(e.t));
        marks.appendChild(b);
      }
    }
  }

  function install(viewer) {
    const config = JSON.parse(byId("twin-timeline-config").textContent);
    // The page's own colours before meshcat's first render (its default is a blue sky).
    const bg = config.background;
    viewer.set_property(["Background"], "top_color", bg);
    viewer.set_property(["Background"], "bottom_color", bg);
    viewer.set_property(["Grid"], "visible", false);
    viewer.set_property(["Axes"], "visible", false);
    // The renderer fills the pane above the timeline (meshcat sizes it to the window).
    const pane = viewer.dom_element, resize = viewer.set_3d_pane_size.bind(viewer);
    viewer.set_3d_pane_size = (w, h) => resize(w === undefined ? pane.offsetWidth : w,
                                               h === undefined ? pane.offsetHeight : h);
    viewer.set_3d_pane_size();
    const player = new Player(viewer, config);
    const update = viewer.animator.update.bind(viewer.animator);
    viewer.animator.update = () => { player.tick(performance.now()); update(); };
    const handle = viewer.handle_command.bind(viewer);
    viewer.handle_command = (cmd) => {
      if (cmd.type === "twin_frame") { player.addFrame(cmd.frame); }
      else if (cmd.type === "twin_bodies") { player.setBodies(cmd.bodies, cmd.legend); }
      else if (cmd.type === "twin_event") { player.addEvent(cmd.event); }
      else { handle(cmd); }
    };
    window.twinTimeline = player;
    return player;
  }

  window.TwinTimeline = { install };
})();
