// The PBSS app page: runs, trials table, live thresholds, replay (three.js), compare, export.
// Everything comes from the app's own API on 127.0.0.1 (pbss_viz/app_server.py); three.js is vendored.
import * as THREE from '/static/vendor/three.module.min.js';
import { OrbitControls } from '/static/vendor/OrbitControls.js';

const OUTCOMES = ['fall', 'bad', 'good', 'discovered', 'unstable'];  // codes: the order of pbss_engine Outcome
const RANK = [0, 1, 3, 2, -1];
const COLOUR = { good: '#28c83c', bad: '#e12323', fall: '#8b1a1a', discovered: '#facd00', unstable: '#c828c8' };
const OBJ_COLOUR = { good: '#28c83c', bad: '#e12323', fall: '#e12323', discovered: '#facd00', unstable: '#c828c8' };
const FAILED = new Set(['bad', 'fall', 'unstable']);
const ROW_H = 22;
const $ = (id) => document.getElementById(id);

const S = {
  runs: [], run: null, data: null, metric: null, base: null, lab: null,
  view: [], sortKey: null, sortDir: 1, sel: -1, chips: new Set(OUTCOMES), scene: null, sceneRun: null,
  replay: null, compareA: null, extra: [],
};
window.pbss = S;  // for scripts and the benchmark

// -- helpers ----------------------------------------------------------------------------------

function message(text) {
  const m = $('message');
  m.hidden = !text;
  m.textContent = text || '';
}

async function api(path, opts) {
  const early = window.pbssEarly;
  let r;
  if (early && early.url === path && !opts) { window.pbssEarly = null; r = (await early.response) || await fetch(path); } else r = await fetch(path, opts);
  let body = null;
  try { body = await r.json(); } catch (e) { body = { error: `${r.status} ${r.statusText}` }; }
  if (!r.ok) throw new Error(body && body.error ? body.error : `${r.status}`);
  return body;
}

function runUrl(run, action, q) {
  return `/api/runs/${run.split('/').map(encodeURIComponent).join('/')}/${action}${q ? '?' + q : ''}`;
}

function fmt(x, d = 3) {
  if (x === null || x === undefined || Number.isNaN(x)) return '';
  if (x !== 0 && (Math.abs(x) < 1e-3 || Math.abs(x) >= 1e4)) return x.toExponential(2);
  return x.toFixed(d);
}

// -- runs ----------------------------------------------------------------------------------------

async function pollRuns() {
  try {
    const r = await api('/api/runs');
    S.runs = r.runs;
    renderRuns(r);
    const cur = S.runs.find((x) => x.run === S.run);
    if (cur && S.data === null && cur.status === 'done' && S.wantRun === S.run) openRun(S.run);  // a live run ended
  } catch (e) { message(e.message); }
}

function renderRuns(r) {
  const box = $('runs');
  $('runs-note').textContent = `${r.runs.length}`;
  const parts = [];
  if (r.message) parts.push(`<div class="run dim">${r.message}</div>`);
  const byDs = new Map();
  for (const x of r.runs) { const k = x.dataset || ''; if (!byDs.has(k)) byDs.set(k, []); byDs.get(k).push(x); }
  for (const [ds, list] of byDs) {
    if (ds) {
      const d = r.datasets.find((y) => y.dataset === ds) || {};
      parts.push(`<div class="dataset">dataset ${ds}: ${d.done ?? '?'}/${d.objects ?? '?'} objects${d.failed && d.failed.length ? `, ${d.failed.length} failed` : ''}</div>`);
    }
    for (const x of list) {
      const c = x.counts || {};
      const chips = OUTCOMES.filter((o) => c[o]).map((o) => `<span class="chip on" style="background:${COLOUR[o]}">${c[o]}</span>`).join('');
      let extra = '';
      if (x.status === 'running') {
        const total = x.candidates || 1;
        extra = `<div>running: ${x.candidates_done ?? 0}/${x.candidates ?? '?'} candidates, ${x.trials} trials${x.counts_provisional ? ' (default thresholds)' : ''}</div><div class="bar"><i style="width:${Math.round(100 * (x.candidates_done || 0) / total)}%"></i></div>`;
      } else if (x.status === 'damaged') {
        extra = `<div>damaged: ${x.error}</div>`;
      } else {
        const when = x.date ? new Date(x.date * 1000).toISOString().slice(0, 16).replace('T', ' ') : '';
        const v = x.validated;
        const val = v ? ` · validated ${v.format || ''}${v.agreement != null ? ` · agrees ${(100 * v.agreement).toFixed(0)} %` : ''}` : '';
        extra = `<div class="dim">${x.candidates} candidates · ${x.trials} trials · ${fmt(x.seconds, 1)} s · ${when} · ${x.config_digest || ''}${x.evaluated ? ' · evaluated' : ''}<span data-testid="run-validated">${val}</span></div>`;
      }
      parts.push(`<div class="run ${x.run === S.run ? 'sel' : ''} ${x.status}" data-run="${x.run}" data-testid="run">
        <a class="cmp" data-cmp="${x.run}" title="compare with the open run">compare</a>
        <div class="name">${x.run}</div><div>${x.object || ''} · ${x.gripper || ''}</div>${chips}${extra}</div>`);
    }
  }
  box.innerHTML = parts.join('');
}

$('runs').addEventListener('click', (ev) => {
  const cmp = ev.target.closest('[data-cmp]');
  if (cmp) { ev.stopPropagation(); compareWith(cmp.dataset.cmp); return; }
  const el = ev.target.closest('[data-run]');
  if (el) openRun(el.dataset.run);
});

async function openRun(run) {
  S.wantRun = run;
  S.run = run;
  S.data = null;
  $('run-title').textContent = run;
  history.replaceState(null, '', `?run=${encodeURIComponent(run)}`);
  renderRuns({ runs: S.runs, datasets: [], message: null });
  let d;
  S.timing = { open: window.pbssEarly ? window.pbssEarly.t : performance.now() };
  try { d = await api(runUrl(run, 'trials', 'format=columns')); } catch (e) { message(e.message); clearTable(); return; }
  if (S.wantRun !== run) return;
  S.timing.fetched = performance.now();
  d.trials = rowsFromColumns(d.columns, d.gravity || [[0, 0, -1]]);
  d.held = d.columns.held;
  message('');
  S.data = d;
  S.base = { ...d.metric };
  prepareColumns(d);
  paintHead(d.columns.extra || []);
  setMetric({ ...d.metric });
  const gs = [...new Set(d.trials.map((t) => t.gravity_id))];
  $('f-gravity').innerHTML = '<option value="">any gravity</option>' + gs.map((g) => `<option value="${g}">g${g}</option>`).join('');
  S.sel = -1;
  S.disagreeOnly = false;
  chips();
  relabel();
  S.timing.painted = performance.now();
  setTimeout(drawMap, 0);  // the map (169 re-labels) after the first paint
  window.dispatchEvent(new Event('pbss-run-loaded'));
}

// the trials table arrives column-wise (GET …/trials?format=columns); rows as GET …/trials gives them
function rowsFromColumns(c, gravity) {
  const k = c.candidates, n = c.cand.length, rows = new Array(n);
  for (let i = 0; i < n; i++) {
    const j = c.cand[i], g = c.gravity_id[i], f = c.forces[i];
    rows[i] = {
      id: k.id[j], key: `${k.id[j]}/g${g}`, gravity_id: g, gravity: gravity[g] || null, mode: k.mode[j],
      outcome: c.outcomes[c.outcome_code[i]], candidate_outcome: k.candidate_outcome[j], saved_outcome: k.saved_outcome[j],
      score: c.score[i], tm: c.tm[i], rm: c.rm[i], tm2: c.tm2[i], rm2: c.rm2[i], half_ok: c.half_ok[i], fell: c.fell[i],
      unstable: c.unstable[i], width: k.width[j], force_left: f[0], force_right: f[1], force_palm: f[2],
      records: c.records[i], off_centring_mm: k.off_centring_mm[j], robust: k.robust[j],
      file_label: k.file_label ? k.file_label[j] : null,
      translation: c.translation ? c.translation[i] : null, rotation: c.rotation ? c.rotation[i] : null,
      contacts_end: c.contacts_end ? c.contacts_end[i] : null,
      confirmed: k.confirmed ? k.confirmed[j] : null, why_not: k.why_not ? k.why_not[j] : null,
    };
  }
  for (const x of c.extra || []) for (let i = 0; i < n; i++) rows[i][`x:${x.key}`] = x.values[i];
  return rows;
}

function clearTable() { S.data = null; S.view = []; $('table-rows').innerHTML = ''; $('table-spacer').style.height = '0px'; $('counts').innerHTML = ''; }

// -- re-labelling (the same arithmetic as pbss_engine.metric.score_poses, per trial) ----------

function prepareColumns(d) {
  const n = d.trials.length;
  const col = (k, T = Float64Array) => { const a = new T(n); for (let i = 0; i < n; i++) a[i] = d.trials[i][k]; return a; };
  const cand = new Int32Array(n);
  const first = [0];
  const ids = [];
  for (let i = 0; i < n; i++) {
    if (i > 0 && d.trials[i].id !== d.trials[i - 1].id) first.push(i);
    cand[i] = first.length - 1;
  }
  for (const f of first) ids.push(d.trials[f].id);
  first.push(n);
  d.cols = {
    tm: col('tm'), rm: col('rm'), tm2: col('tm2'), rm2: col('rm2'), half: col('half_ok', Uint8Array),
    fell: col('fell', Uint8Array), unstable: Uint8Array.from(d.trials, (t) => (t.unstable ? 1 : 0)),
    gravity: col('gravity_id', Int32Array), cand, first: Int32Array.from(first), ids,
    saved: ids.map((_, c) => d.trials[first[c]].saved_outcome),
    surv: Int8Array.from(ids, (_, c) => { const r = d.trials[first[c]].robust; return r === true ? 1 : r === false ? 0 : -1; }),
  };
  // a validated run's own labels per candidate: 1 success, 0 failure, -1 unknown
  d.cols.file = d.agreement ? Int8Array.from(ids, (_, c) => { const f = d.trials[first[c]].file_label; return f === true ? 1 : f === false ? 0 : -1; }) : null;
  d.why = new Map(((d.agreement_saved || {}).disagreements || []).map((r) => [r.id, r.why]));
  d.score = new Float64Array(n); d.code = new Uint8Array(n); d.worst = new Int32Array(ids.length);
}

// PBSS's candidate outcomes under the page's thresholds against the file's labels, counted as
// agreement.json counts them (pbss_engine.orchestration.validate.agreement_table; RunIndex.agreement)
function agreementOf(c, code, worst) {
  const confusion = OUTCOMES.map(() => [0, 0]);  // [file success, file failure] per outcome code
  let agree = 0, held = 0, n = 0;
  const differ = new Set();
  for (let j = 0; j < worst.length; j++) {
    const f = c.file[j];
    if (f < 0) continue;
    const o = code[worst[j]];
    confusion[o][f ? 0 : 1]++;
    if (o === 4) continue;
    n++;
    if ((o === 2) === (f === 1)) agree++; else differ.add(c.ids[j]);
    if ((o === 2 || o === 3) === (f === 1)) held++;
  }
  return { confusion, compared: n, value: n ? agree / n : null, held: n ? held / n : null, differ };
}

function paintAgreement(a) {
  const box = $('agreement');
  box.hidden = !a;
  if (!a) return;
  const pct = (x) => (x === null ? 'n/a' : (100 * x).toFixed(1) + ' %');
  const row = (k, name) => `<tr><th>file: ${name}</th>${OUTCOMES.map((o, i) => `<td data-testid="agree-${o}-${name}">${a.confusion[i][k]}</td>`).join('')}</tr>`;
  const rows = `<tr><th>PBSS:</th>${OUTCOMES.map((o) => `<th style="background:${COLOUR[o]}">${o}</th>`).join('')}</tr>` + row(0, 'success') + row(1, 'failure');
  box.innerHTML = `<div><b>agreement with the file's labels: <span data-testid="agreement-value">${pct(a.value)}</span></b> of ${a.compared} compared (unstable left out) · ${pct(a.held)} counting discovered as held · ${a.differ.size} disagree` +
    `${S.data.source && S.data.source.format ? ` · ${S.data.source.format} file` : ''}</div>` +
    `<table data-testid="confusion">${rows}</table>`;
}

function labelInto(c, m, score, code, worst) {
  const n = c.tm.length;
  const wr = m.w_r;
  for (let i = 0; i < n; i++) {
    if (c.unstable[i]) { score[i] = 0; code[i] = 4; continue; }
    if (c.fell[i]) { score[i] = 0; code[i] = 0; continue; }
    const st = Math.max(0.0, 1.0 - c.tm[i] / m.pos_th);
    const sr = Math.max(0.0, 1.0 - c.rm[i] / m.rot_th);
    const s = m.w_t * st + wr * sr;
    score[i] = s;
    if (s >= m.threshold) { code[i] = 2; continue; }
    let s2 = 0.0;
    if (c.half[i]) {
      const st2 = Math.max(0.0, 1.0 - c.tm2[i] / m.pos_th);
      const sr2 = Math.max(0.0, 1.0 - c.rm2[i] / m.rot_th);
      s2 = m.w_t * st2 + wr * sr2;
    }
    code[i] = s2 >= m.discovered_threshold ? 3 : 1;
  }
  const counts = [0, 0, 0, 0, 0];
  for (let k = 0; k + 1 < c.first.length; k++) {
    let w = c.first[k];
    for (let i = w + 1; i < c.first[k + 1]; i++) {
      const a = RANK[code[i]], b = RANK[code[w]];
      if (a < b || (a === b && score[i] < score[w])) w = i;
    }
    if (worst) worst[k] = w;
    counts[code[w]]++;
  }
  return counts;
}

function relabel() {
  const d = S.data;
  if (!d) return;
  const t0 = performance.now();
  const counts = labelInto(d.cols, S.metric, d.score, d.code, d.worst);
  S.counts = counts;
  const flipped = [];
  for (let k = 0; k < d.cols.ids.length; k++) {
    const now = OUTCOMES[d.code[d.worst[k]]];
    if (d.cols.saved[k] && d.cols.saved[k] !== now) flipped.push({ id: d.cols.ids[k], from: d.cols.saved[k], to: now });
  }
  S.flipped = flipped;
  S.flippedSet = new Set(flipped.map((f) => f.id));
  S.agree = d.cols.file ? agreementOf(d.cols, d.code, d.worst) : null;
  paintAgreement(S.agree);
  $('counts').innerHTML = OUTCOMES.map((o, i) => `<span data-testid="count-${o}" style="background:${COLOUR[o]}">${o} ${counts[i]}</span>`).join('') +
    `<span style="background:#fff">flipped ${flipped.length}</span>` +
    (d.cols.surv.some((x) => x >= 0) ? `<span style="background:#fff" data-testid="precision">precision ${(() => { const p = precisionOf(d.cols, d.code, d.worst); return p.value === null ? 'n/a' : (100 * p.value).toFixed(1) + ' % of ' + p.n; })()}</span>` : '');
  $('flipped').innerHTML = flipped.length ? `<b>flipped (${flipped.length}):</b> ` + flipped.slice(0, 300).map((f) => `<a data-flip="${f.id}" title="${f.from} → ${f.to}">${f.id}</a>`).join('') + (flipped.length > 300 ? ' …' : '') : '<span class="dim">no candidate flipped by these thresholds</span>';
  const moved = ['pos_th', 'rot_th', 'threshold', 'discovered_threshold', 'w_t'].some((k) => S.metric[k] !== S.base[k]);
  if (d.columns.stopped_early && moved) {
    $('flipped').insertAdjacentHTML('afterbegin', `<div data-testid="early-stop-note" class="dim">${d.columns.stopped_early} trials of this run stopped once decided under its own thresholds (--early-stop): under these their labels come from what they recorded and may be approximate; <code>pbss rescore RUN --finish</code> simulates the undecided ones to the end</div>`);
  }
  drawHistogram();
  applyView();
  S.lastRelabelMs = performance.now() - t0;
  if (S.replay && S.replay.views.length) recolourReplay();
}

// -- sliders ---------------------------------------------------------------------------------

const LOG = { pos_th: true, rot_th: true };
function sliderToValue(k, v) {
  if (LOG[k]) return S.base[k] * Math.pow(10, (v - 500) / 500);  // ×1/10 … ×10 of the run's value
  return Number(v);
}
function valueToSlider(k, x) {
  if (LOG[k]) return 500 + 500 * Math.log10(x / S.base[k]);
  return x;
}
function setMetric(m) {
  m.w_r = 1.0 - m.w_t;
  if (m.discovered_threshold < m.threshold) m.discovered_threshold = m.threshold;
  S.metric = m;
  for (const k of ['pos_th', 'rot_th', 'threshold', 'discovered_threshold', 'w_t']) {
    $(`s-${k}`).value = valueToSlider(k, m[k]);
    $(`v-${k}`).textContent = k === 'pos_th' ? `${(m[k] * 1000).toPrecision(3)} mm` : LOG[k] ? m[k].toExponential(2) : m[k].toFixed(3);
  }
}
for (const k of ['pos_th', 'rot_th', 'threshold', 'discovered_threshold', 'w_t']) {
  $(`s-${k}`).addEventListener('input', (ev) => {
    if (!S.data) return;
    const m = { ...S.metric, [k]: sliderToValue(k, ev.target.value) };
    if (k === 'threshold' && m.discovered_threshold < m.threshold) m.discovered_threshold = m.threshold;
    if (k === 'discovered_threshold' && m.discovered_threshold < m.threshold) m.discovered_threshold = m.threshold;
    setMetric(m);
    relabel();
  });
  $(`s-${k}`).addEventListener('change', () => drawMap());
}
$('reset-metric').onclick = () => { if (S.data) { setMetric({ ...S.base }); relabel(); drawMap(); } };
function metricBody() {
  const m = S.metric;
  return JSON.stringify({ metric: { pos_th: m.pos_th, rot_th: m.rot_th, threshold: m.threshold, discovered_threshold: m.discovered_threshold, w_t: m.w_t } });
}
$('save-config').onclick = async () => {
  try {
    const r = await api(runUrl(S.run, 'save-config'), { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: metricBody() });
    message(''); $('flipped').insertAdjacentHTML('afterbegin', `<div>wrote ${r.written} (use: ${r.use})</div>`);
  } catch (e) { message(e.message); }
};
$('apply-metric').onclick = async () => {
  try {
    const r = await api(runUrl(S.run, 'apply'), { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: metricBody() });
    $('flipped').insertAdjacentHTML('afterbegin', `<div>wrote ${r.written.join(', ')}</div>`);
  } catch (e) { message(e.message); }
};
$('flipped').addEventListener('click', (ev) => {
  const a = ev.target.closest('[data-flip]');
  if (!a) return;
  const i = S.data.trials.findIndex((t) => t.id === a.dataset.flip);
  if (i >= 0) selectTrial(i, true);
});

// -- histogram and the pos_th × rot_th map -------------------------------------------------------

function drawHistogram() {
  const cv = $('histogram'), g = cv.getContext('2d'), d = S.data;
  const W = cv.width, H = cv.height, B = 25;
  g.clearRect(0, 0, W, H);
  const bins = OUTCOMES.map(() => new Int32Array(B));
  for (let i = 0; i < d.score.length; i++) bins[d.code[i]][Math.min(B - 1, Math.floor(d.score[i] * B))]++;
  let max = 1;
  for (let b = 0; b < B; b++) { let s = 0; for (const a of bins) s += a[b]; max = Math.max(max, s); }
  const x0 = 24, y0 = H - 16, bw = (W - x0 - 4) / B;
  for (let b = 0; b < B; b++) {
    let y = y0;
    for (const o of [2, 3, 1, 0, 4]) {
      const h = (bins[o][b] / max) * (y0 - 14);
      g.fillStyle = COLOUR[OUTCOMES[o]]; g.fillRect(x0 + b * bw, y - h, bw - 1, h); y -= h;
    }
  }
  const tx = x0 + S.metric.threshold * B * bw;
  g.strokeStyle = '#000'; g.setLineDash([4, 3]); g.beginPath(); g.moveTo(tx, 10); g.lineTo(tx, y0); g.stroke(); g.setLineDash([]);
  g.fillStyle = '#333'; g.font = '10px sans-serif';
  g.fillText('0', x0, H - 4); g.fillText('score of each trial', x0 + 60, H - 4); g.fillText('1', W - 10, H - 4);
  g.fillText(`${max}`, x0 + 3, 9); g.fillText(`threshold ${S.metric.threshold.toFixed(3)}`, Math.min(tx + 3, W - 90), 10);
}

// of the candidates labelled good that `pbss eval` re-simulated, the share still in the hand
function precisionOf(c, code, worst) {
  let n = 0, k = 0;
  for (let j = 0; j < worst.length; j++) {
    if (code[worst[j]] !== 2 || c.surv[j] < 0) continue;
    n++; if (c.surv[j] === 1) k++;
  }
  return { n, k, value: n ? k / n : null };
}

function paintGrid(cv, grid, N, colour) {
  const g = cv.getContext('2d'), cell = (cv.width - 20) / N;
  g.clearRect(0, 0, cv.width, cv.height);
  for (const [a, b, v] of grid) {
    g.fillStyle = v === null ? '#eee' : colour(v);
    g.fillRect(20 + a * cell, (N - 1 - b) * cell, cell, cell);
  }
  const ca = Math.log10(S.metric.pos_th / S.base.pos_th) * ((N - 1) / 2) + (N - 1) / 2;
  const cb = Math.log10(S.metric.rot_th / S.base.rot_th) * ((N - 1) / 2) + (N - 1) / 2;
  g.strokeStyle = '#000'; g.strokeRect(20 + ca * cell, (N - 1 - cb) * cell, cell, cell);
  g.fillStyle = '#333'; g.font = '9px sans-serif';
  g.fillText('pos_th →', 60, cv.height - 2);
  g.save(); g.translate(9, cv.height - 60); g.rotate(-Math.PI / 2); g.fillText('rot_th →', 0, 0); g.restore();
  return cell;
}

// the map re-labels every trial 169 times: a row of cells per task, so clicks and frames go between
function drawMap() {
  const d = S.data;
  if (!d) return;
  const ticket = (S.mapTicket = (S.mapTicket || 0) + 1);
  const N = 13, n = d.score.length;
  const score = new Float64Array(n), code = new Uint8Array(n), worst = new Int32Array(d.cols.ids.length);
  const grid = [], prec = [];
  const known = d.cols.surv.some((x) => x >= 0);
  const metric = { ...S.metric };
  let max = 1, spent = 0, a = 0;
  const row = () => {
    if (ticket !== S.mapTicket || S.data !== d) return;  // a newer map or another run
    const t0 = performance.now();
    for (let b = 0; b < N; b++) {
      const m = { ...metric, pos_th: S.base.pos_th * Math.pow(10, (a - (N - 1) / 2) / ((N - 1) / 2)),
        rot_th: S.base.rot_th * Math.pow(10, (b - (N - 1) / 2) / ((N - 1) / 2)) };
      const c = labelInto(d.cols, m, score, code, worst);
      grid.push([a, b, c[2]]); max = Math.max(max, c[2]);
      if (known) prec.push([a, b, precisionOf(d.cols, code, worst).value]);
    }
    spent += performance.now() - t0;
    if (++a < N) { setTimeout(row, 0); return; }
    S.mapMs = spent;
    paintMap(d, grid, prec, N, max, known);
  };
  row();
}

function paintMap(d, grid, prec, N, max, known) {
  const cell = paintGrid($('map'), grid, N, (v) => { const t = v / max; return `rgb(${Math.round(240 - 200 * t)},${Math.round(240 - 40 * t)},${Math.round(240 - 180 * t)})`; });
  const pcv = $('map-precision');
  pcv.hidden = !known;
  let cap = `left: good candidates per pos_th × rot_th (×1/10…×10 of the run's, max ${max}); click a cell.`;
  if (known) {
    paintGrid(pcv, prec, N, (v) => `rgb(${Math.min(255, Math.round(400 * (1 - v)))},${Math.round(90 + 140 * v)},70)`);
    const p = precisionOf(d.cols, d.code, d.worst);
    S.precision = p;
    cap += ` right: precision against pbss eval's survivors (of the good ones re-simulated, the share still in the hand; grey: none tried); here ${p.value === null ? 'n/a' : (100 * p.value).toFixed(1) + ' %'} of ${p.n}.`;
  } else cap += ' Run pbss eval (robustness) for the precision map.';
  $('map-caption').textContent = cap;
  S.mapGrid = { N, cell };
}

function mapClick(ev) {
  if (!S.mapGrid || !S.data) return;
  const r = ev.currentTarget.getBoundingClientRect(), { N, cell } = S.mapGrid;
  const a = Math.floor((ev.clientX - r.left - 20) / cell), b = N - 1 - Math.floor((ev.clientY - r.top) / cell);
  if (a < 0 || a >= N || b < 0 || b >= N) return;
  setMetric({ ...S.metric, pos_th: S.base.pos_th * Math.pow(10, (a - (N - 1) / 2) / ((N - 1) / 2)), rot_th: S.base.rot_th * Math.pow(10, (b - (N - 1) / 2) / ((N - 1) / 2)) });
  relabel(); drawMap();
}
$('map').addEventListener('click', mapClick);
$('map-precision').addEventListener('click', mapClick);

// -- the trials table (virtualised: only visible rows are in the DOM) ---------------------------

const COLS = [
  ['', null], ['id', 'id'], ['mode', 'mode'], ['g', 'gravity_id'], ['outcome', 'outcome'], ['why', 'reason'], ['file', 'file_label'], ['score', 'score'],
  ['St', 'st'], ['Sr', 'sr'], ['tm mm', 'tm'], ['rm', 'rm'], ['2nd ½', 'second_half'], ['w mm', 'width'],
  ['F L N', 'force_left'], ['F R N', 'force_right'], ['palm', 'force_palm'], ['off mm', 'off_centring_mm'],
  ['robust', 'robust'],
];
const TIPS = { reason: 'why it is not good (under these thresholds): dropped, pivoted, slid, crept or unstable', st: 'St = max(0, 1 − tm/pos_th)', sr: 'Sr = max(0, 1 − rm/rot_th)', tm: 'mean movement per record interval [mm]', rm: 'mean 1 − (q·q′)² per interval', second_half: 'score of the second half of the recording', width: 'candidate width [mm]', force_left: 'mean normal force, left finger [N]', force_right: 'mean normal force, right finger [N]', force_palm: 'mean normal force, palm [N]', off_centring_mm: 'off-centring [mm] (pbss eval)', robust: 'still in the hand under every pbss eval perturbation', file_label: "a validated file's own label (bold: PBSS disagrees)" };
// the run's extra metrics (metric.extra) follow as generic columns: one per field, named by
// results.json's extra_metrics, sortable like the others (nothing here knows any metric)
const esc = (s) => String(s).replace(/[&<>"']/g, (ch) => `&#${ch.charCodeAt(0)};`);
function paintHead(extra) {
  S.extra = extra;
  $('table-head').innerHTML = COLS.map(([h, k]) => `<span data-sort="${k || ''}" title="${TIPS[k] || ''}">${h}</span>`).join('') +
    extra.map((x) => `<span data-sort="x:${esc(x.key)}" data-testid="extra-head" title="${esc(x.metric)}: ${esc(x.description)}${x.unit ? ` [${esc(x.unit)}]` : ''}">${esc(x.field)}${x.unit ? ` ${esc(x.unit)}` : ''}</span>`).join('');
  let css = $('extra-cols');
  if (!css) { css = document.createElement('style'); css.id = 'extra-cols'; document.head.appendChild(css); }
  css.textContent = extra.length ? `#table-head, .trow { grid-template-columns: ${getComputedStyle($('table-head')).gridTemplateColumns.split(' ').slice(0, COLS.length - 1).join(' ')} 50px ${extra.map(() => '76px').join(' ')} 1fr; } #table-rows, #table-spacer { width: ${860 + 78 * extra.length}px; }` : '';
}
paintHead([]);
$('table-head').addEventListener('click', (ev) => {
  const k = ev.target.dataset.sort;
  if (!k) return;
  S.sortDir = S.sortKey === k ? -S.sortDir : 1; S.sortKey = k; applyView();
});

function chips() {
  $('chips').innerHTML = OUTCOMES.map((o) => `<span class="chip ${S.chips.has(o) ? 'on' : ''}" data-chip="${o}" data-testid="chip-${o}" style="background:${COLOUR[o]}">${o}</span>`).join('') +
    `<span class="chip on" data-chip="failed" data-testid="chip-failed" style="background:#f88">failed only</span>` +
    (S.data && S.data.cols.file ? `<span class="chip ${S.disagreeOnly ? 'on' : ''}" data-chip="disagree" data-testid="chip-disagree" style="background:#9cf" title="candidates whose outcome (under these thresholds) differs from the file's label">disagrees with the file</span>` : '');
}
chips();
$('chips').addEventListener('click', (ev) => {
  const c = ev.target.dataset.chip;
  if (!c) return;
  if (c === 'disagree') { S.disagreeOnly = !S.disagreeOnly; } else if (c === 'failed') { S.chips = new Set(FAILED); } else if (S.chips.has(c)) S.chips.delete(c); else S.chips.add(c);
  chips(); applyView();
});
for (const id of ['f-min', 'f-max', 'f-mode', 'f-reason', 'f-gravity', 'f-flipped', 'f-id']) $(id).addEventListener('input', () => applyView());

function rowValue(i, k) {
  const d = S.data, t = d.trials[i];
  if (k === 'score') return d.score[i];
  if (k === 'outcome') return RANK[d.code[i]];
  if (k === 'st' || k === 'sr' || k === 'second_half') return liveTerms(i)[k];
  if (k === 'reason') return reasonOf(i) || '';
  if (k === 'robust') return t.robust === null ? -1 : Number(t.robust);
  if (k === 'file_label') return t.file_label === null ? -1 : Number(t.file_label);
  return t[k] === null ? -Infinity : t[k];
}

// why trial i is not good under the live outcome: pbss_engine.metric.explain's decisions ('' when good,
// null when the run saved no contacts)
function reasonOf(i) {
  const d = S.data, t = d.trials[i], o = OUTCOMES[d.code[i]];
  if (t.translation === null) return null;
  if (o === 'good') return '';
  if (o === 'unstable') return 'unstable';
  const held = t.contacts_end[0] > 0 && t.contacts_end[1] > 0;
  if (o === 'fall' && !held) return 'dropped';
  if (t.rotation > d.held.rad) return 'pivoted';
  return t.translation > d.held.m || o === 'fall' ? 'slid' : 'crept';
}

// the reason with its numbers, and a discovered candidate's confirmation (saved: the run's thresholds)
function whyText(i) {
  const t = S.data.trials[i], r = reasonOf(i);
  if (!r) return '';
  let s = `${r}: moved ${fmt(t.translation * 1000, 2)} mm, turned ${fmt(t.rotation * 180 / Math.PI, 2)}°, contacts at the end L ${t.contacts_end[0]} R ${t.contacts_end[1]} palm ${t.contacts_end[2]}`;
  if (OUTCOMES[S.data.code[i]] === 'discovered') s += t.confirmed === null ? ' · confirmation not simulated (at the run\'s thresholds)' : t.confirmed ? ' · confirmed' : ` · not confirmed: ${t.why_not} (at the run's thresholds)`;
  return s;
}

function liveTerms(i) {
  const c = S.data.cols, m = S.metric;
  if (c.fell[i] || c.unstable[i]) return { st: 0, sr: 0, second_half: 0 };
  const st = Math.max(0, 1 - c.tm[i] / m.pos_th), sr = Math.max(0, 1 - c.rm[i] / m.rot_th);
  let s2 = 0;
  if (c.half[i]) s2 = m.w_t * Math.max(0, 1 - c.tm2[i] / m.pos_th) + m.w_r * Math.max(0, 1 - c.rm2[i] / m.rot_th);
  return { st, sr, second_half: s2 };
}

function applyView() {
  const d = S.data;
  if (!d) return;
  const lo = Number($('f-min').value || 0), hi = Number($('f-max').value || 1);
  const why = $('f-reason').value;
  const mode = $('f-mode').value, grav = $('f-gravity').value, fl = $('f-flipped').checked, idq = $('f-id').value.trim();
  const v = [];
  for (let i = 0; i < d.trials.length; i++) {
    const t = d.trials[i];
    if (!S.chips.has(OUTCOMES[d.code[i]])) continue;
    if (d.score[i] < lo || d.score[i] > hi) continue;
    if (mode && t.mode !== mode) continue;
    if (why && reasonOf(i) !== why) continue;
    if (grav !== '' && String(t.gravity_id) !== grav) continue;
    if (fl && !S.flippedSet.has(t.id)) continue;
    if (S.disagreeOnly && S.agree && !S.agree.differ.has(t.id)) continue;
    if (idq && !t.id.includes(idq)) continue;
    v.push(i);
  }
  if (S.sortKey) {
    const k = S.sortKey, dir = S.sortDir;
    const key = new Map(v.map((i) => [i, rowValue(i, k)]));
    v.sort((a, b) => { const x = key.get(a), y = key.get(b); return (x < y ? -1 : x > y ? 1 : a - b) * dir; });
  }
  S.view = v;
  $('shown').textContent = `${v.length} of ${d.trials.length} trials`;
  $('table-spacer').style.height = `${v.length * ROW_H}px`;
  paintRows();
}

function paintRows() {
  const d = S.data, box = $('table');
  if (!d) return;
  const top = box.scrollTop, h = box.clientHeight || 400;
  const a = Math.max(0, Math.floor(top / ROW_H) - 5), b = Math.min(S.view.length, Math.ceil((top + h) / ROW_H) + 5);
  const out = [];
  for (let r = a; r < b; r++) {
    const i = S.view[r], t = d.trials[i], o = OUTCOMES[d.code[i]], lt = liveTerms(i);
    const fl = S.flippedSet.has(t.id);
    const dis = S.agree && S.agree.differ.has(t.id);
    const file = t.file_label === null ? '' : t.file_label ? 'success' : 'failure';
    out.push(`<div class="trow ${i === S.sel ? 'sel' : ''} ${fl ? 'flipped' : ''}" data-i="${i}" data-testid="trial-row" data-outcome="${o}" style="transform:translateY(${r * ROW_H}px);position:absolute;left:0;right:0">` +
      `<span class="sw" style="background:${COLOUR[o]}"></span><span>${t.id}</span><span>${t.mode}</span><span>g${t.gravity_id}</span>` +
      `<span class="${fl ? 'fl' : ''}" data-testid="row-outcome">${o}${fl ? ' *' : ''}</span>` +
      `<span data-testid="row-why" title="${whyText(i)}">${reasonOf(i) || ''}${t.confirmed !== null && o === 'discovered' ? (t.confirmed ? ' ✓' : ' ✗') : ''}</span>` +
      `<span data-testid="row-file" class="${dis ? 'fl' : ''}" title="${dis ? (d.why.get(t.id) || 'PBSS disagrees') : ''}">${file}</span>` +
      `<span>${fmt(d.score[i])}</span><span>${fmt(lt.st, 2)}</span><span>${fmt(lt.sr, 2)}</span>` +
      `<span>${fmt(t.tm * 1000, 4)}</span><span>${fmt(t.rm)}</span><span>${fmt(lt.second_half, 2)}</span><span>${fmt(t.width * 1000, 1)}</span>` +
      `<span>${fmt(t.force_left, 1)}</span><span>${fmt(t.force_right, 1)}</span><span>${fmt(t.force_palm, 1)}</span>` +
      `<span>${t.off_centring_mm === null ? '' : fmt(t.off_centring_mm, 2)}</span><span data-testid="row-robust">${t.robust === null ? '' : t.robust ? 'held' : 'lost'}</span>` +
      S.extra.map((x) => `<span data-testid="row-extra">${fmt(t[`x:${x.key}`])}</span>`).join('') + '</div>');
  }
  $('table-rows').innerHTML = out.join('');
}
$('table').addEventListener('scroll', () => { $('table-head').scrollLeft = $('table').scrollLeft; requestAnimationFrame(paintRows); });
$('table').addEventListener('click', (ev) => {
  const el = ev.target.closest('[data-i]');
  if (el) selectTrial(Number(el.dataset.i), false);
});

function selectTrial(i, scroll) {
  S.sel = i;
  const r = S.view.indexOf(i);
  if (scroll && r >= 0) {
    const box = $('table');
    if (r * ROW_H < box.scrollTop || r * ROW_H > box.scrollTop + box.clientHeight - ROW_H) box.scrollTop = r * ROW_H - box.clientHeight / 2;
  }
  paintRows();
  const t = S.data.trials[i];
  history.replaceState(null, '', `?run=${encodeURIComponent(S.run)}&trial=${encodeURIComponent(t.key)}`);
  showReplay(t);
}

function stepFailed(dir) {
  const d = S.data;
  if (!d || !S.view.length) return;
  let r = S.view.indexOf(S.sel);
  for (let n = 0; n < S.view.length; n++) {
    r = (r + dir + S.view.length) % S.view.length;
    if (FAILED.has(OUTCOMES[d.code[S.view[r]]])) { selectTrial(S.view[r], true); return; }
  }
}
$('next-failed').onclick = () => stepFailed(1);
$('prev-failed').onclick = () => stepFailed(-1);
document.addEventListener('keydown', (ev) => {
  if (ev.target.tagName === 'INPUT' || ev.target.tagName === 'SELECT') return;
  if (ev.key === 'n') stepFailed(1);
  else if (ev.key === 'p') stepFailed(-1);
  else if (ev.key === 'j' || ev.key === 'k') {
    const r = S.view.indexOf(S.sel) + (ev.key === 'j' ? 1 : -1);
    if (r >= 0 && r < S.view.length) selectTrial(S.view[r], true);
  } else if (ev.key === ' ') { ev.preventDefault(); togglePlay(); }
});

// -- replay (three.js): one trial at a time, loaded on demand --------------------------------

const canvas = $('replay');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
renderer.setSize(440, 330, false);
renderer.setScissorTest(true);
const camera = new THREE.PerspectiveCamera(40, 440 / 330, 0.005, 20);
camera.up.set(0, 0, 1);
const controls = new OrbitControls(camera, canvas);
controls.enableDamping = false;
const player = { playing: false, t: 0, speed: 1, last: 0, frames: 0, fpsT0: 0, fpsN: 0, fps: 0 };
S.player = player;

function buildScene(sc) {
  const geoms = sc.meshes.map((m) => {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(Float32Array.from(m.vertices), 3));
    g.setIndex(new THREE.BufferAttribute(Uint32Array.from(m.faces), 1));
    g.computeVertexNormals();
    return g;
  });
  return { sc, geoms };
}

function makeView(built, trial) {
  const { sc, geoms } = built;
  const scene = new THREE.Scene();
  scene.background = new THREE.Color('#dfe6ea');
  scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6); sun.position.set(0.4, -0.6, 1.0); scene.add(sun);
  const bodies = sc.bodies.map(() => { const o = new THREE.Group(); scene.add(o); return o; });
  const objMats = [];
  sc.meshes.forEach((m, k) => {
    const mat = new THREE.MeshLambertMaterial({ color: new THREE.Color(m.rgba[0], m.rgba[1], m.rgba[2]), transparent: m.rgba[3] < 1, opacity: m.rgba[3] });
    if (m.object) objMats.push(mat);
    bodies[m.body].add(new THREE.Mesh(geoms[k], mat));
  });
  // a floor under the lowest point of the first frame, a gravity arrow, contacts and force arrows
  const f0 = trial.frames[0];
  const box = new THREE.Box3();
  setPoses(bodies, f0.poses, f0.poses, 0);
  scene.updateMatrixWorld(true);
  for (const b of bodies) box.expandByObject(b);
  const size = box.getSize(new THREE.Vector3()).length();
  const floorZ = box.min.z - 0.02;
  const grid = new THREE.GridHelper(1.0, 20, 0x889099, 0xaab0b8);
  grid.rotation.x = Math.PI / 2; grid.position.z = floorZ; scene.add(grid);
  const floor = new THREE.Mesh(new THREE.PlaneGeometry(1.0, 1.0), new THREE.MeshLambertMaterial({ color: 0xc8ced2 }));
  floor.position.z = floorZ - 0.0005; scene.add(floor);
  const gv = new THREE.Vector3(...trial.gravity).normalize();
  const gArrow = new THREE.ArrowHelper(gv, box.getCenter(new THREE.Vector3()).addScaledVector(gv, -size * 0.6), size * 0.45, 0x1565c0, size * 0.12, size * 0.06);
  scene.add(gArrow);
  const dotGeo = new THREE.SphereGeometry(Math.max(0.0025, size * 0.025), 10, 8);
  const dots = new THREE.InstancedMesh(dotGeo, new THREE.MeshBasicMaterial({ color: 0xff6f00, depthTest: false }), 64);
  dots.renderOrder = 10; dots.count = 0; scene.add(dots);
  const arrows = [];
  for (let k = 0; k < 24; k++) {
    const a = new THREE.ArrowHelper(new THREE.Vector3(0, 0, 1), new THREE.Vector3(), 0.01, 0xff3d00, 0.004, 0.002);
    a.visible = false; a.line.material.depthTest = false; a.cone.material.depthTest = false; a.renderOrder = 11;
    scene.add(a); arrows.push(a);
  }
  let fmax = 1e-6;
  for (const fr of trial.frames) for (let k = 0; k + 2 < fr.forces.length; k += 3) fmax = Math.max(fmax, Math.hypot(fr.forces[k], fr.forces[k + 1], fr.forces[k + 2]));
  return { trial, scene, bodies, objMats, dots, arrows, size, fmax, target: box.getCenter(new THREE.Vector3()) };
}

const _q1 = new THREE.Quaternion(), _q2 = new THREE.Quaternion(), _m = new THREE.Matrix4();
function setPoses(bodies, a, b, w) {
  for (let k = 0; k < bodies.length; k++) {
    const o = 7 * k;
    bodies[k].position.set(a[o] + (b[o] - a[o]) * w, a[o + 1] + (b[o + 1] - a[o + 1]) * w, a[o + 2] + (b[o + 2] - a[o + 2]) * w);
    _q1.set(a[o + 4], a[o + 5], a[o + 6], a[o + 3]);  // wxyz → three's xyzw
    _q2.set(b[o + 4], b[o + 5], b[o + 6], b[o + 3]);
    bodies[k].quaternion.slerpQuaternions(_q1, _q2, w);
  }
}

function drawContacts(v, f) {
  const nc = Math.min(64, f.contacts.length / 3);
  for (let c = 0; c < nc; c++) { _m.makeTranslation(f.contacts[3 * c], f.contacts[3 * c + 1], f.contacts[3 * c + 2]); v.dots.setMatrixAt(c, _m); }
  v.dots.count = nc; v.dots.instanceMatrix.needsUpdate = true;
  for (let c = 0; c < v.arrows.length; c++) {
    const a = v.arrows[c];
    if (c >= nc) { a.visible = false; continue; }
    const fx = f.forces[3 * c], fy = f.forces[3 * c + 1], fz = f.forces[3 * c + 2], mag = Math.hypot(fx, fy, fz);
    if (mag <= 1e-9) { a.visible = false; continue; }
    const len = v.size * (0.06 + 0.25 * mag / v.fmax);
    const dir = new THREE.Vector3(fx, fy, fz).divideScalar(mag);
    a.position.set(f.contacts[3 * c], f.contacts[3 * c + 1], f.contacts[3 * c + 2]).addScaledVector(dir, -len);
    a.setDirection(dir); a.setLength(len, len * 0.3, len * 0.15); a.visible = true;
  }
}

function showFrame(v, t) {
  const fr = v.trial.frames, n = fr.length;
  const t0 = fr[0].t, t1 = fr[n - 1].t;
  const tt = Math.min(Math.max(t, t0), t1);
  let k = 0;
  while (k + 1 < n && fr[k + 1].t <= tt) k++;
  const k2 = Math.min(k + 1, n - 1);
  const w = k2 > k ? (tt - fr[k].t) / (fr[k2].t - fr[k].t) : 0;
  setPoses(v.bodies, fr[k].poses, fr[k2].poses, w);
  const f = fr[w < 0.5 ? k : k2];
  drawContacts(v, f);
  // the camera follows the midpoint of the gripper and the object during the lift
  v.scene.updateMatrixWorld(true);
  return { k, phase: f.phase, t: tt };
}

function recolourReplay() {
  for (const v of S.replay.views) {
    const i = S.data.trials.findIndex((x) => x.key === v.trial.key);
    const o = i >= 0 ? OUTCOMES[S.data.code[i]] : v.trial.outcome;
    for (const m of v.objMats) m.color.set(OBJ_COLOUR[o]);
    v.outcome = o;
  }
  // the title: the trial and why it is not good under these thresholds
  if (S.replayHead) { const h = S.replayHead, w = h.i >= 0 ? whyText(h.i) : ''; $('replay-title').textContent = h.text + (w ? ' · ' + w : ''); }
  drawPlots();
}

async function showReplay(t) {
  const run = S.run;
  const ticket = (S.replayTicket = (S.replayTicket || 0) + 1);
  $('replay-title').textContent = `${t.key} · loading…`;
  try {
    if (S.sceneRun !== run) { S.scene = buildScene(await api(runUrl(run, 'scene'))); S.sceneRun = run; }
    const keys = $('all-gravity').checked ? S.data.trials.filter((x) => x.id === t.id).map((x) => x.key) : [t.key];
    const trials = await Promise.all(keys.map((k) => api(runUrl(run, 'replay', `trial=${encodeURIComponent(k)}`))));
    if (ticket !== S.replayTicket) return;
    const views = trials.map((tr) => makeView(S.scene, tr));
    const first = S.replay === null;
    S.replay = { views, main: trials[keys.indexOf(t.key)] || trials[0] };
    if (first || S.camSize !== views[0].size) {
      const v = views[0], c = v.target;
      camera.position.set(c.x + v.size * 1.3, c.y - v.size * 1.9, c.z + v.size * 0.9);
      controls.target.copy(c); S.camSize = v.size;
    }
    player.t = trials[0].frames[0].t;
    player.playing = true;
    player.firstFrameAt = performance.now();
    player.firstFrameShown = 0;
    S.replayHead = { i: S.data.trials.indexOf(t), text: `${t.key} · ${t.mode} · gravity ${JSON.stringify(trials[0].gravity)}${t.unstable ? ' · unstable: ' + t.unstable : ''}` };
    recolourReplay();
    message('');
  } catch (e) { message(e.message); $('replay-title').textContent = t.key; }
}
$('all-gravity').addEventListener('change', () => { if (S.sel >= 0) showReplay(S.data.trials[S.sel]); });

function togglePlay() { player.playing = !player.playing; player.last = 0; }
$('play').onclick = togglePlay;
$('speed').onchange = (ev) => { player.speed = Number(ev.target.value); };
$('scrub').addEventListener('input', (ev) => {
  if (!S.replay) return;
  const fr = S.replay.views[0].trial.frames;
  player.playing = false;
  player.t = fr[0].t + (fr[fr.length - 1].t - fr[0].t) * ev.target.value / 1000;
});

const _follow = new THREE.Vector3();
function followAndRender(views) {
  const v0 = views[0];
  const box = new THREE.Box3();
  for (const b of v0.bodies) box.expandByObject(b);
  box.getCenter(_follow);
  const shift = _follow.clone().sub(controls.target).multiplyScalar(0.15);
  controls.target.add(shift); camera.position.add(shift);
  controls.update();
  const n = views.length, cols = Math.ceil(Math.sqrt(n)), rows = Math.ceil(n / cols);
  const W = 440 / cols, H = 330 / rows;
  camera.aspect = W / H; camera.updateProjectionMatrix();
  for (let i = 0; i < n; i++) {
    const x = (i % cols) * W, y = 330 - (Math.floor(i / cols) + 1) * H;
    renderer.setViewport(x, y, W, H); renderer.setScissor(x, y, W, H);
    renderer.render(views[i].scene, camera);
  }
}

function animate(now) {
  requestAnimationFrame(animate);
  if (S.live && S.live.view && S.live.state) {
    const v = S.live.view, st = S.live.state, f = st.frame;
    if (f.poses) { setPoses(v.bodies, f.poses, f.poses, 0); drawContacts(v, f); }
    for (const m of v.objMats) m.color.set(f.colour || '#d98c40');
    v.scene.updateMatrixWorld(true);
    followAndRender([v]);
    $('phase').textContent = `live · ${st.phase} · ${fmt(f.t ?? 0, 3)} s · step ${st.step ?? 0}/${st.nstep ?? ''}${st.paused ? ' · paused' : ''}`;
    return;
  }
  if (!S.replay) { renderer.setScissor(0, 0, 440, 330); renderer.setViewport(0, 0, 440, 330); renderer.setClearColor(0xdfe6ea); renderer.clear(); return; }
  const views = S.replay.views, fr = views[0].trial.frames, t0 = fr[0].t, t1 = fr[fr.length - 1].t;
  if (player.playing) {
    const dt = player.last ? (now - player.last) / 1000 : 0;
    player.t += dt * player.speed;
    if (player.t > t1) player.t = t0 + ((player.t - t0) % Math.max(1e-6, t1 - t0));
  }
  player.last = player.playing ? now : 0;
  let info = null;
  for (const v of views) { const r = showFrame(v, player.t); if (v === views[0]) info = r; }
  // follow: keep the gripper and the object in view (the target moves with their midpoint)
  followAndRender(views);
  const n = views.length;
  $('phase').textContent = `${info.phase} · ${info.t.toFixed(3)} s${n > 1 ? ` · ${n} gravity directions` : ''} · ${views.map((v) => v.outcome).join(', ')}`;
  $('scrub').value = String(Math.round(1000 * (info.t - t0) / Math.max(1e-9, t1 - t0)));
  $('time').textContent = `${fmt(info.t, 2)} / ${fmt(t1, 2)} s`;
  $('play').textContent = player.playing ? '❚❚' : '▶';
  player.frames++;
  if (!player.fpsT0) player.fpsT0 = now;
  player.fpsN++;
  if (now - player.fpsT0 > 1000) { player.fps = player.fpsN * 1000 / (now - player.fpsT0); player.fpsT0 = now; player.fpsN = 0; }
  if (player.firstFrameAt && !player.firstFrameShown) player.firstFrameShown = performance.now();
  markCursor(info.t);
}
requestAnimationFrame(animate);

// -- plots: score per record, movement per interval with pos_th / rot_th, finger forces --------

function plot(cv, xs, series, opts) {
  const g = cv.getContext('2d', { willReadFrequently: true }), W = cv.width, H = cv.height, L = 44, R = 8, T = 16, B = 18;
  g.clearRect(0, 0, W, H);
  g.font = '10px sans-serif';
  const x0 = Math.min(...xs), x1 = Math.max(...xs, x0 + 1e-9);
  let y1 = opts.ymax ?? 0;
  for (const s of series) for (const y of s.y) if (Number.isFinite(y)) y1 = Math.max(y1, y);
  if (opts.ymax === undefined) for (const l of opts.lines || []) y1 = Math.max(y1, l.y * 1.15);
  y1 = y1 || 1;
  const X = (x) => L + (W - L - R) * (x - x0) / (x1 - x0), Y = (y) => H - B - (H - B - T) * y / y1;
  g.strokeStyle = '#999'; g.strokeRect(L, T, W - L - R, H - B - T);
  g.fillStyle = '#333'; g.fillText(fmt(y1, 3), 2, T + 8); g.fillText('0', L - 10, H - B); g.fillText(`${fmt(x0, 2)} s`, L, H - 4); g.fillText(`${fmt(x1, 2)} s`, W - R - 36, H - 4);
  g.fillText(opts.title, L + 4, T - 4);
  let lx = W - R - 6;
  for (const s of [...series].reverse()) {
    g.strokeStyle = s.colour; g.lineWidth = 1.5; g.beginPath();
    s.y.forEach((y, i) => { const px = X(xs[i]), py = Y(y); if (i) g.lineTo(px, py); else g.moveTo(px, py); });
    g.stroke();
    const w = g.measureText(s.label).width; lx -= w + 18;
    g.fillStyle = s.colour; g.fillRect(lx, T - 10, 10, 3); g.fillStyle = '#333'; g.fillText(s.label, lx + 12, T - 6);
  }
  for (const l of opts.lines || []) {
    g.strokeStyle = l.colour; g.setLineDash([4, 3]); g.beginPath(); g.moveTo(L, Y(l.y)); g.lineTo(W - R, Y(l.y)); g.stroke(); g.setLineDash([]);
    g.fillStyle = l.colour; g.fillText(l.label, L + 4, Y(l.y) - 2);
  }
  g.lineWidth = 1;
  cv._x = X; cv._range = [x0, x1];
}

function drawPlots() {
  if (!S.replay) return;
  for (const id of ['plot-score', 'plot-move', 'plot-force']) $(id)._saved = null;
  const tr = S.replay.main, r = tr.records, m = S.metric;
  const i = S.data.trials.findIndex((x) => x.key === tr.key);
  // the running score under the current thresholds, from the saved per-interval terms
  const sc = [];
  let sp = 0, sq = 0;
  for (let k = 0; k < r.t.length; k++) {
    if (k > 0) { sp += r.dp[k]; sq += r.dq[k]; }
    const tm = k ? sp / k : 0, rm = k ? sq / k : 0;
    sc.push(m.w_t * Math.max(0, 1 - tm / m.pos_th) + m.w_r * Math.max(0, 1 - rm / m.rot_th));
  }
  plot($('plot-score'), r.t, [{ y: sc, colour: '#1565c0', label: 'running score' }],
    { title: `score per record (${i >= 0 ? OUTCOMES[S.data.code[i]] : tr.outcome})`, ymax: 1, lines: [{ y: m.threshold, colour: '#000', label: 'threshold' }, { y: m.discovered_threshold, colour: '#b8860b', label: 'discovered' }] });
  plot($('plot-move'), r.t, [{ y: r.dp.map((x) => x / m.pos_th), colour: '#d84315', label: 'Δp / pos_th' }, { y: r.dq.map((x) => x / m.rot_th), colour: '#6a1b9a', label: 'Δq / rot_th' }],
    { title: `movement per interval (pos_th ${fmt(m.pos_th * 1000, 3)} mm, rot_th ${fmt(m.rot_th)})`, lines: [{ y: 1, colour: '#000', label: 'pos_th = rot_th = 1' }] });
  plot($('plot-force'), r.t, [0, 1, 2].map((k) => ({ y: r.forces.map((f) => f[k]), colour: ['#2e7d32', '#0277bd', '#757575'][k], label: ['left finger', 'right finger', 'palm'][k] })),
    { title: 'normal force [N]' });
}

function markCursor(t) {
  for (const id of ['plot-score', 'plot-move', 'plot-force']) {
    const cv = $(id);
    if (!cv._x) continue;
    const g = cv.getContext('2d', { willReadFrequently: true });
    if (cv._saved) g.putImageData(cv._saved.img, cv._saved.x, 0);
    const x = Math.round(cv._x(Math.min(Math.max(t, cv._range[0]), cv._range[1])));
    cv._saved = { img: g.getImageData(x - 1, 0, 3, cv.height), x: x - 1 };
    g.fillStyle = 'rgba(0,0,0,0.5)'; g.fillRect(x, 0, 1, cv.height);
  }
}

// -- compare --------------------------------------------------------------------------------

async function compareWith(other) {
  if (!S.run || other === S.run) { message('open a run first, then click compare on another run of the same object'); return; }
  try {
    const c = await api(`/api/compare?a=${encodeURIComponent(S.run)}&b=${encodeURIComponent(other)}`);
    const box = $('compare');
    box.hidden = false;
    const row = (o) => `<tr><td>${o}</td><td>${c.a.counts[o]}</td><td>${c.b.counts[o]}</td></tr>`;
    box.innerHTML = `<b>compare</b> <a id="cmp-close">close</a><table><tr><th></th><th>${c.a.run}<br><span class="dim">${c.a.gripper}</span></th><th>${c.b.run}<br><span class="dim">${c.b.gripper}</span></th></tr>${OUTCOMES.map(row).join('')}` +
      `<tr><td>candidates</td><td>${c.a.candidates}</td><td>${c.b.candidates}</td></tr></table>` +
      `<div>${c.common} in common (${c.only_a} only left, ${c.only_b} only right); ${c.differ.length} differ:</div>` +
      `<table data-testid="compare-differ">${c.differ.slice(0, 500).map((d) => `<tr data-cmpid="${d.id}"><td><a>${d.id}</a></td><td style="color:${COLOUR[d.a]}">${d.a}</td><td style="color:${COLOUR[d.b]}">${d.b}</td></tr>`).join('')}</table>`;
    $('cmp-close').onclick = () => { box.hidden = true; };
  } catch (e) { message(e.message); }
}
$('compare').addEventListener('click', (ev) => {
  const tr = ev.target.closest('[data-cmpid]');
  if (!tr || !S.data) return;
  const i = S.data.trials.findIndex((t) => t.id === tr.dataset.cmpid);
  if (i >= 0) selectTrial(i, true);
});

// -- export (paper presets: pbss_viz.paper_media) ---------------------------------------------

$('export-go').onclick = async () => {
  if (!S.data) return;
  const ids = [...new Set(S.view.map((i) => S.data.trials[i].id))];
  const body = JSON.stringify({ ids, kind: $('export-kind').value, preset: $('export-preset').value, slow_motion: Number($('export-slow').value), metric: JSON.parse(metricBody()).metric });
  const bar = $('export-progress'), out = $('export-result');
  out.textContent = '';
  try {
    let job = await api(runUrl(S.run, 'export'), { method: 'POST', headers: { 'Content-Type': 'application/json' }, body });
    bar.hidden = false;
    while (job.state === 'running') {
      await new Promise((r) => setTimeout(r, 500));
      job = await api(`/api/jobs/${job.id}`);
      bar.max = Math.max(1, job.total); bar.value = job.done;
    }
    if (job.state === 'failed') { message(job.error); return; }
    out.innerHTML = job.files.map((f) => f.endsWith('.mp4') ? `<video src="${f}" controls autoplay muted loop data-testid="export-video"></video>` : `<img src="${f}" data-testid="export-still">`).join('') +
      job.files.map((f) => `<a href="${f}" download>${f.split('/').pop()}</a> `).join('');
  } catch (e) { message(e.message); }
};

// -- live mode: the run's candidates simulated again at wall-clock pace (starts paused) --------

async function liveStart() {
  if (!S.data) return;
  const ids = [...new Set(S.view.map((i) => S.data.trials[i].id))];
  const from = S.sel >= 0 ? ids.indexOf(S.data.trials[S.sel].id) : 0;
  try {
    if (S.sceneRun !== S.run) { S.scene = buildScene(await api(runUrl(S.run, 'scene'))); S.sceneRun = S.run; }
    const st = await api(runUrl(S.run, 'live'), { method: 'POST', headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ ids: ids.slice(Math.max(0, from)), speed: Number($('live-speed').value) }) });
    S.live = { sid: st.id, state: null, view: null, key: null };
    $('live-controls').hidden = false;
    pollLive();
  } catch (e) { message(e.message); }
}

async function pollLive() {
  const live = S.live;
  if (!live) return;
  try {
    const st = await api(`/api/live/${live.sid}`);
    if (S.live !== live) return;
    const key = `${st.candidate_id}/g${st.gravity_id}`;
    if (st.frame && st.frame.poses && (key !== live.key || !live.view)) {
      live.view = makeView(S.scene, { key, gravity: st.gravity, frames: [{ ...st.frame, t: 0, phase: st.phase }] });
      live.view.fmax = 100;
      live.key = key;
      const c = live.view.target;
      camera.position.set(c.x + live.view.size * 1.3, c.y - live.view.size * 1.9, c.z + live.view.size * 0.9);
      controls.target.copy(c);
    }
    live.state = st;
    $('live-status').textContent = `${st.index + 1}/${st.total} ${key} · ${st.mode} · ${st.phase} · step ${st.step}/${st.nstep}` +
      `${st.paused ? ' · paused' : ''}${st.outcome ? ` · ${st.outcome} ${st.score ?? ''}` : ''}${st.done ? ' · done' : ''}${st.error ? ' · ' + st.error : ''}` +
      ` · saved ${st.saved} to ${st.saving_to}`;
    $('live-history').innerHTML = (st.history || []).slice(-12).map((h) => `<span style="color:${h.color}">${h.id}/g${h.gravity_id} ${h.outcome}${h.score !== null ? ' ' + h.score : ''}</span>`).join(' · ');
    if (st.finished) return;
  } catch (e) { message(e.message); return; }
  setTimeout(pollLive, 33);
}

async function liveControl(body) {
  if (!S.live) return;
  try { await api(`/api/live/${S.live.sid}/control`, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) }); } catch (e) { message(e.message); }
}
$('live-start').onclick = liveStart;
$('live-resume').onclick = () => liveControl({ action: 'resume' });
$('live-pause').onclick = () => liveControl({ action: 'pause' });
$('live-step').onclick = () => liveControl({ action: 'step', steps: 10 });
$('live-skip').onclick = () => liveControl({ action: 'skip' });
$('live-speed').onchange = () => liveControl({ action: 'speed', speed: Number($('live-speed').value) });
$('live-stop').onclick = async () => { await liveControl({ action: 'quit' }); S.live = null; $('live-controls').hidden = true; };

// -- start -------------------------------------------------------------------------------------

window.addEventListener('resize', () => paintRows());
(async () => {
  const q = new URLSearchParams(location.search);
  const run = q.get('run');
  const listed = pollRuns();  // the runs list and the asked-for run load side by side
  setInterval(pollRuns, 2000);
  if (!run) await listed;
  if (run) {
    await openRun(run);
    const key = q.get('trial');
    if (key && S.data) {
      const i = S.data.trials.findIndex((t) => t.key === key);
      if (i >= 0) selectTrial(i, true); else message(`no trial '${key}' in run '${run}'`);
    }
  } else if (S.runs.length) {
    const done = S.runs.find((r) => r.status === 'done');
    if (done) openRun(done.run);
  }
})();
