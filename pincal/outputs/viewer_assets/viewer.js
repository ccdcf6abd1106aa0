// pincal viewer page: builds the scene of the embedded JSON (pincal/viewer_page.py) with meshcat's
// three.js and drives the controls. Scene coordinates are the calibrated robot's base frame
// (Z up, metres); everything hangs under one root placed by the scene's `view`.
(function () {
  "use strict";
  const THREE = MeshCat.THREE;
  const D = JSON.parse(document.getElementById("pincal-data").textContent);
  const viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  // a light background (the CSS gradient of the pane, behind a transparent canvas): meshcat's
  // own one is a 1x2 RGB texture that some WebGL implementations read misaligned
  viewer.set_property(["Background"], "visible", false);
  // the page's panel has every control: meshcat's own "Open Controls" (dat.GUI) would duplicate it
  if (viewer.gui && viewer.gui.domElement) viewer.gui.domElement.style.display = "none";
  const grid = viewer.scene_tree.find(["Grid", "<object>"]).object;
  grid.material.transparent = true;
  grid.material.opacity = 0.3;

  // -- rigid transforms: 12 numbers = rows of [R | t] --------------------------------------
  function m12(a, o) {
    o = o || 0;
    return new THREE.Matrix4().set(
      a[o], a[o + 1], a[o + 2], a[o + 3], a[o + 4], a[o + 5], a[o + 6], a[o + 7],
      a[o + 8], a[o + 9], a[o + 10], a[o + 11], 0, 0, 0, 1);
  }
  // exp6 of k * [v, w] (Pinocchio's order) as a Matrix4: R = exp3(k w), t = V(k w) k v
  function exp6(xi, k) {
    const v = new THREE.Vector3(xi[0], xi[1], xi[2]).multiplyScalar(k);
    const w = new THREE.Vector3(xi[3], xi[4], xi[5]).multiplyScalar(k);
    const t2 = w.lengthSq(), t = Math.sqrt(t2);
    const a = t < 1e-4 ? 0.5 - t2 / 24 + (t2 * t2) / 720 : (1 - Math.cos(t)) / t2;
    const b = t < 1e-4 ? 1 / 6 - t2 / 120 + (t2 * t2) / 5040 : (t - Math.sin(t)) / (t2 * t);
    const wv = new THREE.Vector3().crossVectors(w, v), wwv = new THREE.Vector3().crossVectors(w, wv);
    const p = v.clone().add(wv.multiplyScalar(a)).add(wwv.multiplyScalar(b));
    const M = t < 1e-15 ? new THREE.Matrix4() : new THREE.Matrix4().makeRotationAxis(w.clone().divideScalar(t), t);
    return M.setPosition(p);
  }
  const PLACE0 = D.placements.map((p) => m12(p));
  const FRAME0 = D.frames.map((f) => m12(f.placement));
  const AXES = D.joints.map((j) => new THREE.Vector3().fromArray(j.axis));
  // the placements at exaggeration k: M_cal * exp6(k log6(M_cal^-1 M_nom)) (viewer.exaggerate), k = 0: calibrated
  const placementCache = new Map();
  function placementsAt(k) {
    if (!placementCache.has(k)) {
      if (placementCache.size > 64) placementCache.clear();
      placementCache.set(k, k === 0 ? { base: new THREE.Matrix4(), joints: PLACE0, frames: FRAME0 } : {
        base: exp6(D.base_twist, k),
        joints: PLACE0.map((M, i) => M.clone().multiply(exp6(D.twists[i], k))),
        frames: FRAME0.map((M, i) => M.clone().multiply(exp6(D.frames[i].twist, k))),
      });
    }
    return placementCache.get(k);
  }

  // T_0_j = T_0_parent * M_j(k) * X_j(q); k = 0: the calibrated robot, k > 0: the ghost at exaggeration k
  function kinematics(k, values) {
    const P = placementsAt(k);
    const joints = [P.base.clone()];
    const X = new THREE.Matrix4();
    D.joints.forEach((j, i) => {
      if (j.kind === "R") X.makeRotationAxis(AXES[i], values[j.offset]);
      else if (j.kind === "P") X.makeTranslation(AXES[i].x * values[j.offset], AXES[i].y * values[j.offset],
        AXES[i].z * values[j.offset]);
      else X.copy(m12(values, j.offset));
      joints.push(joints[j.parent].clone().multiply(P.joints[i]).multiply(X));
    });
    const frames = D.frames.map((f, i) => joints[f.parent].clone().multiply(P.frames[i]));
    return { joints: joints, frames: frames };
  }

  // -- scene graph ---------------------------------------------------------------------------
  const root = new THREE.Group();
  root.name = "pincal";
  viewer.scene_tree.find(["pincal"]).set_object(root);
  if (D.view) { root.matrixAutoUpdate = false; root.matrix.copy(m12(D.view)); }
  const R = D.camera.radius;
  const unitCylinder = new THREE.CylinderGeometry(1, 1, 1, 12);
  const unitSphere = new THREE.SphereGeometry(1, 16, 12);
  const materials = {};
  function material(colour, opacity, kind) {
    const key = colour + "/" + opacity + "/" + (kind || "");
    if (!materials[key]) {
      const options = { color: new THREE.Color(colour) };
      if (opacity < 1) Object.assign(options, { transparent: true, opacity: opacity, depthWrite: false });
      materials[key] = kind === "basic" ? new THREE.MeshBasicMaterial(options) : new THREE.MeshLambertMaterial(options);
      if (kind === "wire") materials[key].wireframe = true;
    }
    return materials[key];
  }
  function group(parent, name) {
    const g = new THREE.Group();
    g.name = name;
    parent.add(g);
    return g;
  }
  // a cylinder from a to b (THREE.Vector3), radius r
  const Y = new THREE.Vector3(0, 1, 0);
  function placeTube(mesh, a, b, r) {
    const d = new THREE.Vector3().subVectors(b, a);
    const len = d.length();
    mesh.visible = len > 1e-9;
    if (!mesh.visible) return;
    mesh.position.addVectors(a, b).multiplyScalar(0.5);
    mesh.quaternion.setFromUnitVectors(Y, d.divideScalar(len));
    mesh.scale.set(r, len, r);
  }
  function tube(parent, colour, opacity) {
    const m = new THREE.Mesh(unitCylinder, material(colour, opacity));
    parent.add(m);
    return m;
  }
  const TRIAD = ["#e41a1c", "#2ca02c", "#1f4ed8"];
  function triad(parent, size, opacity) {
    const g = group(parent, "triad");
    const o = new THREE.Vector3();
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]].forEach((e, i) => {
      placeTube(tube(g, TRIAD[i], opacity), o, new THREE.Vector3().fromArray(e).multiplyScalar(size), size * 0.06);
    });
    return g;
  }

  // meshes: decoded once, shared by both robots
  function bytes(b64) {
    const s = atob(b64);
    const u = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return u.buffer;
  }
  const GEOMETRIES = D.meshes.map((m) => {
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(bytes(m.positions)), 3));
    const index = m.index_type === "u16" ? new Uint16Array(bytes(m.index)) : new Uint32Array(bytes(m.index));
    g.setIndex(new THREE.BufferAttribute(index, 1));
    m.groups.forEach((grp, k) => g.addGroup(grp[0], grp[1], k));
    g.computeVertexNormals();
    return g;
  });
  const PRIMITIVES = {
    box: (s) => new THREE.BoxGeometry(s[0], s[1], s[2]),
    cylinder: (s) => new THREE.CylinderGeometry(s[0], s[0], s[1], 24).rotateX(Math.PI / 2),
    sphere: (s) => new THREE.SphereGeometry(s[0], 24, 16),
  };

  function robot(name, ghost) {
    const g = group(root, name);
    const frames = D.frames.map((f) => {
      const fg = group(g, f.name);
      fg.matrixAutoUpdate = false;
      return fg;
    });
    D.visuals.forEach((v) => {
      let mesh;
      if (v.mesh !== undefined) {
        const colours = D.meshes[v.mesh].groups.map((grp) => v.colour || grp[2] || "#b3b3b3");
        const mats = colours.map((c) => (ghost ? material(D.colours.ghost, 0.3) : material(c, 1)));
        mesh = new THREE.Mesh(GEOMETRIES[v.mesh], mats);
      } else {
        mesh = new THREE.Mesh(PRIMITIVES[v.primitive](v.size),
          ghost ? material(D.colours.ghost, 0.3) : material(v.colour || "#b3b3b3", 1));
      }
      mesh.matrixAutoUpdate = false;
      mesh.matrix.copy(m12(v.origin));
      if (v.scale) mesh.matrix.scale(new THREE.Vector3().fromArray(v.scale));
      if (ghost) mesh.renderOrder = 2;
      frames[v.frame].add(mesh);
    });
    const tool = triad(frames[D.tool], 0.08 * R, ghost ? 0.5 : 1);
    const skeleton = group(g, "skeleton");
    const colour = ghost ? D.colours.ghost : D.colours.skeleton;
    const links = D.joints.map(() => tube(skeleton, colour, ghost ? 0.5 : 1));
    links.push(tube(skeleton, colour, ghost ? 0.5 : 1)); // to the measured frame
    const knots = D.joints.map(() => {
      const s = new THREE.Mesh(unitSphere, material(colour, ghost ? 0.5 : 1));
      s.scale.setScalar(0.012 * R);
      skeleton.add(s);
      return s;
    });
    return { group: g, frames: frames, tool: tool, skeleton: skeleton, links: links, knots: knots };
  }
  const calibrated = robot("calibrated", false);
  const ghost = robot("nominal", true);

  function pose(robot, kin) {
    kin.frames.forEach((M, i) => { robot.frames[i].matrix.copy(M); robot.frames[i].matrixWorldNeedsUpdate = true; });
    const p = kin.joints.map((M) => new THREE.Vector3().setFromMatrixPosition(M));
    D.joints.forEach((j, i) => {
      placeTube(robot.links[i], p[j.parent], p[i + 1], 0.006 * R);
      robot.knots[i].position.copy(p[i + 1]);
    });
    const t = new THREE.Vector3().setFromMatrixPosition(kin.frames[D.tool]);
    placeTube(robot.links[D.joints.length], p[D.frames[D.tool].parent], t, 0.006 * R);
  }

  // -- measurements and errors -----------------------------------------------------------------
  const STOPS = D.colour_scale.map((c) => new THREE.Color(c));
  function colourOf(mm, key) { // on the scale of the after- or the before-errors
    const x = Math.max(0, Math.min(1, mm / D.scales_mm[key])) * (STOPS.length - 1);
    const i = Math.min(Math.floor(x), STOPS.length - 2);
    return "#" + STOPS[i].clone().lerp(STOPS[i + 1], x - i).getHexString();
  }
  function rotationExp(w) { // exp3 of a rotation vector, as a Matrix4
    const a = w.length();
    return a < 1e-15 ? new THREE.Matrix4() : new THREE.Matrix4().makeRotationAxis(w.clone().divideScalar(a), a);
  }
  function rotationLog(M) { // log3 of the rotation part of M, a Vector3
    const q = new THREE.Quaternion().setFromRotationMatrix(M);
    if (q.w < 0) q.set(-q.x, -q.y, -q.z, -q.w);
    const s = Math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z);
    if (s < 1e-15) return new THREE.Vector3(2 * q.x, 2 * q.y, 2 * q.z);
    const angle = 2 * Math.atan2(s, q.w);
    return new THREE.Vector3(q.x, q.y, q.z).multiplyScalar(angle / s);
  }
  const measuredLayer = group(root, "measured");
  const afterLayer = group(root, "errors after");
  const beforeLayer = group(root, "errors before");
  const SETS = D.sets.map((s) => {
    const n = s.labels.length;
    const cal = [];
    for (let i = 0; i < n; i++) cal.push(kinematics(0, s.motions[i]).frames[D.tool]);
    // poses by error, worst first (file order when the set has no measurements)
    const byError = (key) => {
      const idx = Array.from({ length: n }, (_, i) => i);
      if (s.errors) idx.sort((a, b) => s.errors[key][b] - s.errors[key][a] || a - b);
      return idx;
    };
    const order = { file: Array.from({ length: n }, (_, i) => i), after: byError("after_mm"), before: byError("before_mm") };
    const rank = new Array(n);
    order.after.forEach((i, r) => { rank[i] = r; });
    const set = { data: s, cal: cal, nom: null, nomK: null, visible: true, items: [], order: order, rank: rank };
    if (!s.measured) return set;
    const m = group(measuredLayer, s.name), a = group(afterLayer, s.name), b = group(beforeLayer, s.name);
    for (let i = 0; i < n; i++) {
      const glyph = s.measured.R ? triad(m, 0.05 * R, 1)
        : new THREE.Mesh(unitSphere, material(D.colours.measured, 1));
      if (!s.measured.R) { glyph.scale.setScalar(0.008 * R); m.add(glyph); }
      glyph.matrixAutoUpdate = false;
      set.items.push({
        glyph: glyph,
        after: tube(a, colourOf(s.errors.after_mm[i], "after"), 1),
        before: tube(b, colourOf(s.errors.before_mm[i], "before"), 0.55),
      });
    }
    return set;
  });

  // the measured frame at exaggeration k: p_pred + k (p_meas - p_pred), R_pred exp(k log(R_pred^T R_meas))
  function exaggeratedMeasurement(s, i, k) {
    const P = s.cal[i];
    const pc = new THREE.Vector3().setFromMatrixPosition(P);
    const pm = new THREE.Vector3().fromArray(s.data.measured.p[i]);
    const p = pc.clone().add(pm.sub(pc).multiplyScalar(k));
    const M = new THREE.Matrix4();
    if (s.data.measured.R) {
      const r = s.data.measured.R[i];
      const Rm = new THREE.Matrix4().set(r[0], r[1], r[2], 0, r[3], r[4], r[5], 0, r[6], r[7], r[8], 0, 0, 0, 0, 1);
      const Rc = new THREE.Matrix4().extractRotation(P);
      const w = rotationLog(Rc.clone().transpose().multiply(Rm)).multiplyScalar(k);
      M.copy(Rc).multiply(rotationExp(w));
    }
    M.setPosition(p);
    return M;
  }

  // the nominal predictions of a set's measured frame at exaggeration k (the before-tubes' start)
  function nominalAt(s, k) {
    if (s.nomK !== k) {
      s.nom = s.data.motions.map((m) => kinematics(k, m).frames[D.tool]);
      s.nomK = k;
    }
    return s.nom;
  }

  // -- state -------------------------------------------------------------------------------------
  const state = { level: D.default_level, set: 0, pose: 0, show: D.default_show, order: "file", follow: true,
    playing: false, layers: {} };
  const r0 = 0.005 * R;
  // a halo around the current pose's measurement: the eye finds it among many
  const halo = new THREE.Mesh(unitSphere, material("#ffb000", 0.35, "basic"));
  halo.scale.setScalar(0.03 * R);
  halo.renderOrder = 3;
  root.add(halo);

  function isShown(s, si, i) {
    if (!s.visible) return false;
    if (state.show === "all") return true;
    if (si === state.set && i === state.pose) return true;
    return state.show !== "current" && s.rank[i] < +state.show;
  }
  function updateMeasurements() {
    const k = state.level;
    halo.visible = false;
    SETS.forEach((s, si) => {
      const nom = s.items.length ? nominalAt(s, k) : null;
      const many = state.show === "all" && s.items.length > 100;
      s.items.forEach((it, i) => {
        const selected = si === state.set && i === state.pose;
        const shown = isShown(s, si, i);
        const M = exaggeratedMeasurement(s, i, k);
        it.glyph.matrix.copy(M);
        if (!s.data.measured.R) it.glyph.matrix.scale(new THREE.Vector3().setScalar((selected ? 2 : 1) * 0.008 * R));
        else if (selected) it.glyph.matrix.scale(new THREE.Vector3().setScalar(1.6));
        it.glyph.matrixWorldNeedsUpdate = true;
        const end = new THREE.Vector3().setFromMatrixPosition(M);
        placeTube(it.after, new THREE.Vector3().setFromMatrixPosition(s.cal[i]), end, (selected ? 2.2 : 1) * r0);
        placeTube(it.before, new THREE.Vector3().setFromMatrixPosition(nom[i]), end, (selected ? 1.4 : 0.6) * r0);
        it.after.visible = it.after.visible && shown;
        it.before.visible = it.before.visible && shown;
        // the current pose opaque, the others fainter the more of them there are
        const faint = many ? 0.3 : state.show === "all" ? 0.6 : 0.85;
        it.after.material = material(colourOf(s.data.errors.after_mm[i], "after"), selected ? 1 : faint);
        it.before.material = material(colourOf(s.data.errors.before_mm[i], "before"), selected ? 0.8 : faint * 0.5);
        if (s.data.measured.R) {
          it.glyph.children.forEach((c, a) => { c.material = material(TRIAD[a], selected ? 1 : faint * 0.7); });
        }
        it.glyph.visible = shown;
        if (selected && shown) { halo.position.copy(end); halo.visible = true; }
      });
    });
  }
  let shown = null; // the joint motions the robots are drawn at
  let glide = 0; // id of the running transition
  function drawRobots(values) {
    shown = values;
    pose(calibrated, kinematics(0, values));
    pose(ghost, kinematics(state.level, values));
    viewer.set_dirty();
  }
  // while playing, glide from the drawn motions to the pose's in 0.5 s (axis values linearly;
  // full transforms jump at the end)
  function updateRobots(animate) {
    const target = D.sets[state.set].motions[state.pose];
    const from = shown;
    const id = ++glide;
    if (!animate || !from || from.length !== target.length) { drawRobots(target); return; }
    const t0 = performance.now();
    const mixable = new Array(target.length).fill(false);
    D.joints.forEach((j) => { if (j.kind !== "M") mixable[j.offset] = true; });
    const step = (now) => {
      if (id !== glide) return;
      const t = Math.min(1, (now - t0) / 500), e = t * t * (3 - 2 * t);
      drawRobots(t < 1 ? target.map((v, i) => (mixable[i] ? from[i] + e * (v - from[i]) : from[i])) : target);
      if (t < 1) requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  }
  const fmt = (x, d) => (x === null || x === undefined ? "–" : x.toFixed(d));
  const kText = (k) => (k < 10 ? k.toFixed(1) : k < 100 ? k.toFixed(0) : String(Math.round(k / 5) * 5));
  function updateReadout() {
    const s = D.sets[state.set], i = state.pose, e = s.errors, S = SETS[state.set];
    const at = S.order[state.order].indexOf(i);
    let h = `<div class="pose-title">${escapeHtml(s.name)} pose ${escapeHtml(s.labels[i])} (${i + 1} of ${s.labels.length})</div>`;
    if (e) h += `<div class="hint">${S.rank[i] + 1} of ${s.labels.length} by the error after (1: the worst)</div>`;
    if (state.order !== "file") h += `<div class="hint">${at + 1} of ${s.labels.length} in this order</div>`;
    if (e) {
      h += "<table><tr><th></th><th>before</th><th>after</th></tr>";
      h += `<tr><td>|Δp| [mm]</td><td>${fmt(e.before_mm[i], 3)}</td><td>${fmt(e.after_mm[i], 3)}</td></tr>`;
      if (e.after_mrad) h += `<tr><td>|Δθ| [mrad]</td><td>${fmt(e.before_mrad[i], 2)}</td><td>${fmt(e.after_mrad[i], 2)}</td></tr>`;
      ["x", "y", "z"].forEach((c, k) => {
        h += `<tr><td>Δ${c} [mm]</td><td>${fmt(e.before_xyz_mm[i][k], 3)}</td><td>${fmt(e.after_xyz_mm[i][k], 3)}</td></tr>`;
      });
      h += "</table><div class='hint'>Δ = measured − predicted, in the measurement frame.</div>";
    } else {
      h += "<div class='hint'>no measurement for this configuration</div>";
    }
    h += "<div class='joints'>" + s.joint_names.map((n, k) => `${escapeHtml(n)} ${fmt(s.q[i][k], 2)} ${s.q_units[k]}`).join(" · ") + "</div>";
    document.getElementById("pc-readout").innerHTML = h;
    document.getElementById("pc-k-value").textContent = `×${kText(state.level)}`;
  }
  function escapeHtml(t) {
    return String(t).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
  }
  function refresh(animate) {
    updateRobots(animate);
    updateMeasurements();
    updateReadout();
    applyLayers();
    document.getElementById("pc-pose").value = SETS[state.set].order[state.order].indexOf(state.pose);
    document.getElementById("pc-k").value = Math.log10(state.level);
    document.querySelectorAll("#pc-levels button").forEach((b) => b.classList.toggle("active", +b.dataset.level === state.level));
    viewer.set_dirty();
  }

  // -- layers --------------------------------------------------------------------------------------
  const LAYERS = {
    // the calibrated robot's meshes; the triad of its predicted frame stays
    calibrated: (on) => { calibrated.frames.forEach((f) => f.children.forEach((c) => { c.visible = on || c.name === "triad"; })); },
    ghost: (on) => { ghost.group.visible = on; },
    skeleton: (on) => { calibrated.skeleton.visible = on; ghost.skeleton.visible = on; },
    measured: (on) => { measuredLayer.visible = on; },
    after: (on) => { afterLayer.visible = on; },
    before: (on) => { beforeLayer.visible = on; },
    grid: (on) => { viewer.scene_tree.find(["Grid"]).object.visible = on; },
  };
  function applyLayers() {
    Object.keys(LAYERS).forEach((k) => LAYERS[k](state.layers[k] !== false));
    glyphGroups.forEach((g, kind) => { g.visible = state.layers["glyph-" + kind] !== false; });
  }
  document.querySelectorAll("input[data-layer]").forEach((box) => {
    if (box.dataset.layer === "skeleton" && !D.skeleton) box.checked = false;
    state.layers[box.dataset.layer] = box.checked;
    box.addEventListener("change", () => { state.layers[box.dataset.layer] = box.checked; refresh(); });
  });
  document.querySelectorAll("input[data-set]").forEach((box) => {
    box.addEventListener("change", () => {
      SETS.filter((s) => s.data.name === box.dataset.set).forEach((s) => { s.visible = box.checked; });
      refresh();
    });
  });
  document.getElementById("pc-show").value = state.show;
  document.getElementById("pc-show").addEventListener("change", (ev) => { state.show = ev.target.value; refresh(); });
  document.getElementById("pc-order").addEventListener("change", (ev) => {
    state.order = ev.target.value;
    selectPosition(0); // the first in the new order: the worst pose when sorted by error
  });
  document.getElementById("pc-follow").addEventListener("change", (ev) => {
    state.follow = ev.target.checked;
    if (state.follow) followPose(); else frameCamera();
  });

  // other measurement kinds
  const glyphGroups = new Map();
  D.glyphs.forEach((g) => {
    if (!glyphGroups.has(g.kind)) glyphGroups.set(g.kind, group(root, "glyphs " + g.kind));
    const parent = group(glyphGroups.get(g.kind), g.label || g.kind);
    parent.matrixAutoUpdate = false;
    parent.matrix.copy(m12(g.T));
    const s = g.size, c = D.colours.measured;
    if (g.kind === "point") {
      const m = new THREE.Mesh(unitSphere, material(c, 1));
      m.scale.setScalar(s / 2);
      parent.add(m);
    } else if (g.kind === "plane") {
      parent.add(new THREE.Mesh(new THREE.PlaneGeometry(s, s), material("#7f8ea3", 0.35)));
      placeTube(tube(parent, c, 1), new THREE.Vector3(), new THREE.Vector3(0, 0, 0.3 * s), 0.01 * s);
    } else if (g.kind === "sphere") {
      const m = new THREE.Mesh(unitSphere, material("#7f8ea3", 1, "wire"));
      m.scale.setScalar(s);
      parent.add(m);
    } else if (g.kind === "frustum") {
      const h = 0.4 * s, o = new THREE.Vector3();
      const corners = [[h, h], [-h, h], [-h, -h], [h, -h]].map((xy) => new THREE.Vector3(xy[0], xy[1], s));
      corners.forEach((p, i) => {
        placeTube(tube(parent, c, 1), o, p, 0.01 * s);
        placeTube(tube(parent, c, 1), p, corners[(i + 1) % 4], 0.01 * s);
      });
    }
  });

  // -- controls -------------------------------------------------------------------------------------
  const setSelect = document.getElementById("pc-set");
  const slider = document.getElementById("pc-pose");
  D.sets.forEach((s, i) => { setSelect.add(new Option(`${s.name} (${s.labels.length})`, String(i))); });
  function selectSet(i) {
    state.set = i;
    state.pose = Math.min(state.pose, D.sets[i].labels.length - 1);
    slider.max = String(D.sets[i].labels.length - 1);
    setSelect.value = String(i);
  }
  // a pose by its index in the set, or by its position in the chosen order (slider, ◀ ▶, play)
  function selectPose(i, animate) {
    const n = D.sets[state.set].labels.length;
    state.pose = ((i % n) + n) % n;
    refresh(animate);
    if (state.follow) followPose();
  }
  function selectPosition(p, animate) {
    const order = SETS[state.set].order[state.order];
    selectPose(order[((p % order.length) + order.length) % order.length], animate);
  }
  const position = () => SETS[state.set].order[state.order].indexOf(state.pose);
  setSelect.addEventListener("change", () => { selectSet(+setSelect.value); refresh(); });
  slider.addEventListener("input", () => selectPosition(+slider.value));
  document.getElementById("pc-prev").addEventListener("click", () => selectPosition(position() - 1));
  document.getElementById("pc-next").addEventListener("click", () => selectPosition(position() + 1));
  const playButton = document.getElementById("pc-play");
  let timer = null;
  function play(on) {
    state.playing = on;
    playButton.textContent = on ? "Pause" : "Play";
    if (timer) clearInterval(timer);
    timer = on ? setInterval(() => selectPosition(position() + 1, true), 1200) : null;
  }
  playButton.addEventListener("click", () => play(!state.playing));
  document.querySelectorAll("#pc-levels button").forEach((b) => {
    b.addEventListener("click", () => { if (!b.disabled) setLevel(+b.dataset.level); });
  });
  // continuous exaggeration, log scale from x1 to the largest that keeps the ghost on screen
  function setLevel(k) {
    state.level = Math.max(1, Math.min(D.k_max, k));
    refresh();
  }
  document.getElementById("pc-k").addEventListener("input", (ev) => setLevel(Math.pow(10, +ev.target.value)));
  document.addEventListener("keydown", (ev) => {
    if (ev.target.tagName === "SELECT" || ev.target.tagName === "INPUT") return;
    if (ev.key === "ArrowRight") selectPosition(position() + 1);
    else if (ev.key === "ArrowLeft") selectPosition(position() - 1);
    else if (ev.key === " ") { play(!state.playing); ev.preventDefault(); }
  });

  // -- camera: frame the robot and the measurements -----------------------------------------------------
  function frameCamera() {
    const c = D.camera.centre, d = D.camera.direction;
    const cam = viewer.camera;
    cam.fov = 40;
    const aspect = Math.max(cam.aspect || 1, 0.2);
    const half = Math.atan(Math.tan((cam.fov * Math.PI) / 360) * Math.min(1, aspect));
    const dist = (1.05 * R) / Math.sin(half);
    // three.js world = meshcat scene rotated -90 deg about x: (x, y, z) -> (x, z, -y)
    const target = new THREE.Vector3(c[0], c[2], -c[1]);
    cam.position.set(c[0] + dist * d[0], c[2] + dist * d[2], -(c[1] + dist * d[1]));
    cam.near = dist / 100;
    cam.far = dist * 100;
    cam.updateProjectionMatrix();
    viewer.controls.target.copy(target);
    viewer.controls.update();
    viewer.set_dirty();
  }
  // the camera keeps its direction and distance and turns to the current pose's measured frame
  // (the calibrated prediction where the set has no measurement)
  function followPose() {
    const S = SETS[state.set], i = state.pose;
    const p = S.items.length ? new THREE.Vector3().setFromMatrixPosition(exaggeratedMeasurement(S, i, state.level))
      : new THREE.Vector3().setFromMatrixPosition(S.cal[i]);
    p.applyMatrix4(root.matrix);
    const target = new THREE.Vector3(p.x, p.z, -p.y); // (three.js world: meshcat scene rotated -90 deg about x)
    const cam = viewer.camera;
    cam.position.add(new THREE.Vector3().subVectors(target, viewer.controls.target));
    viewer.controls.target.copy(target);
    viewer.controls.update();
    viewer.set_dirty();
  }
  document.getElementById("pc-frame").addEventListener("click", frameCamera);

  selectSet(0);
  refresh();
  requestAnimationFrame(() => {
    viewer.set_3d_pane_size();
    frameCamera();
    requestAnimationFrame(() => requestAnimationFrame(() => { window.pincal.ready = true; }));
  });

  // for scripts and tests: the state, and where the page put each frame (scene coordinates, 4x4 rows)
  window.pincal = {
    ready: false,
    state: () => JSON.parse(JSON.stringify(state)),
    frame: (layer, name) => {
      const r = layer === "nominal" ? ghost : calibrated;
      const i = D.frames.findIndex((f) => f.name === name);
      return i < 0 ? null : r.frames[i].matrix.clone().transpose().toArray();
    },
    measurement: (set, i) => exaggeratedMeasurement(SETS[set], i, state.level).clone().transpose().toArray(),
    // what is drawn: per set, the indices of the poses whose measurement shows
    shownPoses: () => SETS.map((s) => s.items.map((it, i) => (it.glyph.visible ? i : -1)).filter((i) => i >= 0)),
    colour: (set, i, key) => "#" + SETS[set].items[i][key].material.color.getHexString(),
    cameraTarget: () => viewer.controls.target.toArray(),
    setLevel: setLevel,
    selectPose: selectPose,
    viewer: viewer,
  };
})();
