// The page: names this device, checks it meets the pipeline's limits, runs the server's jobs
// in order through the executor and posts each job's rows to the server, which stores them
// in the results CSVs.  ?autorun=1 presses Run; ?results=1 keeps each job's results arrays
// for window.fluidbench.results(jobId) (a test compares them with the native pipeline's, and
// the case each choose op took, "chosen", with the native host's);
// ?gpuclock=force calibrates the GPU timer on a software renderer too (tests its path).

import {
  ContextLost, Executor, JobError, RecordError, chooseClock, deviceName, encode, measureOverhead,
  median, renderer, shortfall,
} from "./executor.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const token = document.querySelector('meta[name="fluidbench-token"]')?.content ?? "";
const PREVIEW = "preview";
const TUNE = "tune"; // the page's own tuning (record.py's TUNE): tuned jobs run its fastest
const RETRIES = 5;
// the finest step performance.now() takes in any browser: a stage below it is recorded at it
const RESOLUTION_MS = 0.005;

/** What the page is doing, for the headless driver and tests (window.fluidbench.state). */
const state = {
  phase: "loading", // loading | ready | running | done | failed
  device: null, renderer: null, browser: null,
  jobs: 0, job: 0, repetition: 0, repetitions: 0,
  rows: 0, batches: 0, failed: 0, overhead_ms: null, error: null,
  clock: "wall", clock_why: null, // the stages' clock and why (the GPU's where calibrated)
  half_rounding: null, // {channels: mode} of a float32 -> half-float texture copy here
  tuned: null, // the fastest tune job here: {id, variant, config, ms}
};
const tuning = []; // every tune job measured here: {id, variant, config, ms (median frame)}
const kept = new Map();
let lastKept = null;
window.fluidbench = {
  state,
  results: (id) => kept.get(id ?? lastKept) ?? null,
  run: () => start(),
};

let gl = null;
let server = null;
let running = false;
const pace = { done: 0, total: 0, started: 0 };

/** One line for the terminal of `fluidbench serve --headless` (it prints these). */
function say(line) {
  console.log(`fluidbench: ${line}`);
}

// --------------------------------------------------------------------------- start

async function main() {
  const canvas = $("view");
  gl = canvas.getContext("webgl2", { antialias: false, alpha: false, depth: false,
                                     stencil: false, preserveDrawingBuffer: false,
                                     powerPreference: "high-performance" });
  state.browser = browserName(navigator.userAgent);
  canvas.addEventListener("webglcontextlost", () => {
    show("status", new ContextLost().message, "failed");
    if (!running) fail(new ContextLost());
  });
  const short = shortfall(gl);
  if (gl) {
    state.renderer = renderer(gl);
    gl.clearColor(0.06, 0.09, 0.13, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
  }
  state.device = gl ? deviceName(state.renderer) : "unknown";
  $("device-detail").textContent = `${state.renderer ?? "no WebGL2"} · ${state.browser}`;
  if (short) {
    $("device-name").textContent = state.device;
    show("limits", `Falls short of the pipeline's limits: ${short}. Nothing runs.`, "short");
    return fail(new Error(`this device falls short of the pipeline's limits: ${short}`));
  }
  show("limits", "Meets the pipeline's limits (WebGL2, textures, transform feedback).", "ok");
  try {
    server = await getJSON(`/api/jobs?device=${encodeURIComponent(state.device)}`);
  } catch (error) {
    return fail(error);
  }
  if (server.device_label) state.device = server.device_label;
  $("device-name").textContent = state.device;
  const jobs = measured();
  const todo = jobs.filter((j) => !j.done);
  state.jobs = jobs.length;
  show("status", `${jobs.length} jobs of profile ${server.profile}`
                 + (jobs.length > todo.length ? `, ${jobs.length - todo.length} already measured here` : "")
                 + ". Press Run.");
  state.phase = "ready";
  const button = $("run");
  button.disabled = false;
  button.addEventListener("click", () => start());
  say(`device ${state.device} (${state.renderer}, ${state.browser}): meets the limits; `
      + `${jobs.length} jobs, profile ${server.profile}`);
  if (params.get("autorun") === "1") start();
}

function measured() {
  return server.jobs.filter((job) => job.id !== PREVIEW);
}

async function start() {
  if (running || state.phase !== "ready") return;
  running = true;
  state.phase = "running";
  $("run").disabled = true;
  const run = newRunId();
  try {
    const executor = new Executor(gl);
    // how this device fills half-float textures (gpu.storage = "f16" jobs round so, and
    // their rows say so); a probe that cannot run here leaves the other jobs to run
    try {
      state.half_rounding = executor.halfRounding();
    } catch (error) {
      if (!(error instanceof JobError)) throw error;
      state.half_rounding = { 1: "unknown", 2: "unknown", 4: "unknown" };
      say(`half floats: the rounding probe does not run here (${error.message})`);
    }
    say(`half floats round: ${halfRoundingText()}`);
    state.overhead_ms = measureOverhead(executor);
    show("overhead", `Executor overhead: ${fmt(state.overhead_ms)} ms a pass (a one-element `
                     + "pass, its copy and a sync point, timed alone; median of 40).");
    say(`executor overhead ${fmt(state.overhead_ms)} ms a pass`);
    const chosen = await chooseClock(executor, state.renderer, params.get("gpuclock") === "force");
    state.clock = chosen.clock;
    state.clock_why = chosen.why;
    const clockText = `stages timed by the ${chosen.clock === "gpu" ? "GPU's timer queries"
      : "wall clock between sync points"} (${chosen.why}`
      + `${chosen.ratio ? `; timer / wall x${chosen.ratio.toPrecision(3)}` : ""})`;
    show("clock", `Clock: ${clockText}.`);
    say(`clock: ${clockText}`);
    const jobs = measured();
    pace.total = jobs.filter((j) => j.available && !j.done)
      .reduce((sum, j) => sum + j.warmup + j.repeats, 0);
    pace.started = performance.now();
    const preview = server.jobs.find((job) => job.id === PREVIEW && job.available);
    if (preview) await showPreview(executor, preview);
    for (let k = 0; k < jobs.length; k++) await runJob(executor, jobs[k], k, jobs.length, run);
    state.phase = "done";
    $("bar").value = 1;
    const failed = state.failed ? `, ${state.failed} jobs without a time (see their notes)` : "";
    show("status", `Done: ${plural(state.rows, "row")} stored in ${plural(state.batches, "batch")}${failed}.`);
    $("detail").textContent = "";
    say(`done: ${plural(state.rows, "row")} stored in ${plural(state.batches, "batch")}${failed}`);
  } catch (error) {
    fail(error);
  } finally {
    running = false;
  }
}

function fail(error) {
  const message = oneLine(error?.message ?? String(error));
  state.phase = "failed";
  state.error = message;
  $("run").disabled = true;
  show("status", message, "failed");
  say(`failed: ${message}`);
}

// --------------------------------------------------------------------------- jobs

/** The preview: a job the source offers to show the fluid before any measured one; run
 *  untimed (its times are dropped) and never posted. */
async function showPreview(executor, job) {
  show("status", "Preview of the fluid…");
  try {
    executor.load(await getRecord(job.id));
    try {
      executor.setup();
      for (let r = 0; r < executor.repetitions; r++) {
        executor.run(r);
        await nextTask();
      }
    } finally {
      executor.release();
    }
  } catch (error) {
    if (!(error instanceof JobError)) throw error;
    $("detail").textContent = `no preview here: ${error.message}`;
  }
}

async function runJob(executor, job, k, count, run) {
  const what = `${job.experiment} ${job.point}`;
  state.job = k + 1;
  state.repetition = 0;
  state.repetitions = job.warmup + job.repeats;
  const item = addResult(job);
  if (job.done) {
    item.sent.textContent = "already measured here with this profile: skipped";
    say(`job ${k + 1}/${count} ${what}: skipped, already measured here`);
    return;
  }
  show("status", `Job ${k + 1} of ${count}: ${job.experiment} · ${job.point}`);
  let rows;
  let summary;
  if (!job.available) {
    rows = unmeasured(job, job.reason, run);
    summary = `not run: ${job.reason}`;
  } else {
    try {
      const choice = job.tuned ? chooseTuned() : null;
      rows = await measure(executor, job, run, choice);
      summary = medians(job, rows);
      if (job.experiment === TUNE) {
        const frames = rows.filter((row) => row.stage === "frame").map((row) => row.ms);
        tuning.push({ id: job.id, variant: job.variant, config: String(job.tune ?? job.variant),
                      ms: median(frames) });
      }
    } catch (error) {
      if (!(error instanceof JobError)) throw error;
      state.failed += 1;
      rows = unmeasured(job, error.message, run);
      summary = `no time: ${error.message}`;
    }
  }
  item.times.textContent = summary;
  item.sent.textContent = "sending…";
  try {
    const answer = await post(rows, `${run}.${k}`);
    item.sent.textContent = answer.duplicate ? "stored (already, by an earlier try)" : "stored";
    item.sent.classList.add("stored");
  } catch (error) {
    item.sent.textContent = "not stored";
    item.sent.classList.add("failed");
    throw error;
  }
  say(`job ${k + 1}/${count} ${what}: ${summary}; ${plural(rows.length, "row")} stored`);
}

function halfRoundingText() {
  return Object.entries(state.half_rounding)
    .map(([c, mode]) => `${c} channel${c > 1 ? "s" : ""} ${mode}`).join(", ");
}

/** The tune job whose frames were fastest here, for a tuned job (said once, when chosen). */
function chooseTuned() {
  if (!tuning.length) throw new JobError("no tuning ran on this device, so there is no best to run");
  const fastest = tuning.reduce((a, b) => (b.ms < a.ms ? b : a));
  if (state.tuned?.id !== fastest.id) {
    state.tuned = fastest;
    const text = `best here, as tuned in this browser: ${fastest.variant} (${fmt(fastest.ms)} ms `
      + `a frame, the fastest of ${plural(tuning.length, "combination")})`;
    show("tuned", `Tuned: ${text}.`);
    say(text);
  }
  return fastest;
}

/** The job's warm-ups and timed repetitions: rows for every timed repetition's stages;
 *  ``choice``: the tune job a tuned job's record is made with (its rows say so in config). */
async function measure(executor, job, run, choice = null) {
  const record = await getRecord(job.id, choice?.id);
  const total = job.warmup + job.repeats;
  if (record?.repetitions?.length !== total) {
    throw new RecordError(`job ${job.id}: its record has ${record?.repetitions?.length} `
                          + `repetitions, the job ${job.warmup} warm-ups + ${job.repeats}`);
  }
  executor.load(record);
  try {
    const slots = job.stages.map((stage) => {
      const slot = executor.stages.indexOf(stage);
      if (slot < 0) {
        throw new RecordError(`job ${job.id}: stage ${stage} is not in its record `
                              + `(${executor.stages.join(", ") || "no stages"})`);
      }
      return slot;
    });
    executor.setup();
    // what the native run of this record measured about its work (not its time)
    const base = { ...recordColumns(record), ...baseRow(job, run) };
    base.note = `executor overhead ${fmt(state.overhead_ms)} ms a pass`;
    if (record.arrays.some((array) => array.storage === "f16")) {
      base.note += `; half floats round here: ${halfRoundingText()}`;
    }
    if (choice) {
      base.config = [job.columns.config, `tuned in this browser: ${choice.config}`]
        .filter(Boolean).join("; ").slice(0, 1000);
    }
    const rows = [];
    for (let r = 0; r < total; r++) {
      state.repetition = r + 1;
      progress(job, r, total);
      const gpu = state.clock === "gpu";
      const ms = executor.run(r, gpu);
      const first = rows.length;
      if (r >= job.warmup) {
        const repeat = r - job.warmup;
        const timestamp = nowStamp();
        job.stages.forEach((stage, i) => {
          rows.push({ ...base, stage, repeat, ms: roundMs(ms[slots[i]]), timestamp });
        });
        // the whole frame is the wall clock's on every device, as natively
        if (job.frame) rows.push({ ...base, stage: "frame", repeat, ms: roundMs(executor.total), timestamp });
      }
      pace.done += 1;
      await nextTask();
      if (gl.isContextLost()) throw new ContextLost();
      if (gpu && r >= job.warmup) {
        // the GPU's readings arrive after the event loop turns; a repetition without one
        // keeps its wall-clock rows, each row saying which clock it has
        const times = await executor.gpuTimesSoon();
        if (times !== null) {
          job.stages.forEach((stage, i) => {
            rows[first + i].ms = roundMs(times[slots[i]]);
            rows[first + i].clock = "gpu";
          });
        }
      }
    }
    if (params.get("results") === "1") {
      const out = {};
      for (const [name, bytes] of Object.entries(executor.results())) out[name] = encode(bytes);
      out.chosen = Array.from(executor.chosen);  // the case each choose op took
      kept.set(job.id, out);
      lastKept = job.id;
    }
    return rows;
  } finally {
    executor.release();
  }
}

/** A record's work columns (jobs.py WORK_COLUMNS): numbers, or short strings. */
function recordColumns(record) {
  const out = {};
  for (const [name, value] of Object.entries(record.columns ?? {})) {
    if (!/^[a-z_]{1,40}$/.test(name)
        || !(Number.isFinite(value) || (typeof value === "string" && value.length <= 100))) {
      throw new RecordError(`record.columns.${name.slice(0, 40)}: ${JSON.stringify(value)}`);
    }
    out[name] = value;
  }
  return out;
}

/** The columns every row of a job has. */
function baseRow(job, run) {
  return {
    ...job.columns,
    experiment: job.experiment, variant: job.variant, device: state.device,
    renderer: `WebGL2 ${state.renderer} (${state.browser})`.slice(0, 1000),
    clock: "wall", commit: server.commit, profile: server.profile, point: job.point, run,
  };
}

/** A job with no time: one row a stage, ms empty, the note saying why (never missing). */
function unmeasured(job, reason, run) {
  const base = baseRow(job, run);
  const timestamp = nowStamp();
  return [...job.stages, ...(job.frame ? ["frame"] : [])].map((stage) => ({
    ...base, stage, repeat: 0, ms: "", note: oneLine(reason).slice(0, 1000), timestamp,
  }));
}

function medians(job, rows) {
  const stages = [...job.stages, ...(job.frame ? ["frame"] : [])];
  const parts = stages.map((stage) => {
    const ms = rows.filter((row) => row.stage === stage).map((row) => row.ms);
    return `${stage} ${fmt(median(ms))} ms`;
  });
  return `${parts.join(", ")} (median of ${job.repeats})`;
}

// --------------------------------------------------------------------------- the server

async function getJSON(url) {
  const response = await fetch(url, { cache: "no-store" });
  const answer = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(`the server answered ${response.status}: ${answer.error ?? response.statusText}`);
  return answer;
}

/** A job's record; a point the native side cannot record (422) is the job's, not the page's,
 *  failure. */
async function getRecord(id, choice = undefined) {
  const query = `id=${encodeURIComponent(id)}`
    + (choice === undefined ? "" : `&choice=${encodeURIComponent(choice)}`);
  const response = await fetch(`/api/record?${query}`, { cache: "no-store" });
  const answer = await response.json().catch(() => ({}));
  if (response.status === 422) throw new JobError(`no record: ${answer.error}`);
  if (!response.ok) {
    throw new Error(`the server answered ${response.status} for job ${id}'s record: `
                    + `${answer.error ?? response.statusText}`);
  }
  return answer;
}

/** Post one batch; a lost connection or a server error is tried again with the same batch
 *  id (the server stores a batch once), a refusal stops the run with its reason. */
async function post(rows, batch) {
  if (gl.isContextLost()) throw new ContextLost(); // nothing from a lost context is posted
  const body = JSON.stringify({ token, batch, rows });
  for (let attempt = 0; ; attempt++) {
    let response;
    try {
      response = await fetch("/results", { method: "POST", body,
                                           headers: { "Content-Type": "application/json" } });
    } catch (error) {
      if (attempt >= RETRIES) throw new Error(`could not reach the server to store rows (${error.message})`);
      await sleep(500 * 2 ** attempt);
      continue;
    }
    const answer = await response.json().catch(() => ({}));
    if (response.ok) {
      state.rows += rows.length;
      state.batches += 1;
      return answer;
    }
    if (response.status >= 500 && attempt < RETRIES) {
      await sleep(500 * 2 ** attempt);
      continue;
    }
    throw new Error(`the server refused the rows (${response.status}): ${answer.error ?? response.statusText}`);
  }
}

// --------------------------------------------------------------------------- display

function show(id, text, kind) {
  const element = $(id);
  element.textContent = text;
  element.classList.remove("ok", "short", "failed");
  if (kind) element.classList.add(kind);
}

function progress(job, r, total) {
  const phase = r < job.warmup ? `warm-up ${r + 1} of ${job.warmup}`
                               : `repetition ${r - job.warmup + 1} of ${job.repeats}`;
  let left = "";
  if (pace.done > 0) {
    const each = (performance.now() - pace.started) / pace.done;
    left = ` · about ${duration(each * (pace.total - pace.done))} left`;
  }
  $("detail").textContent = `${phase}${left}`;
  $("bar").value = pace.total ? pace.done / pace.total : 0;
}

function addResult(job) {
  const item = document.createElement("li");
  const what = document.createElement("span");
  what.textContent = `${job.experiment} · ${job.point}: `;
  const times = document.createElement("span");
  times.className = "times";
  const sent = document.createElement("span");
  sent.className = "sent";
  item.append(what, times, " · ", sent);
  $("results").append(item);
  return { times, sent };
}

// --------------------------------------------------------------------------- helpers

function browserName(ua) {
  const rules = [
    [/EdgA?\/(\d+)/, "Edge"], [/SamsungBrowser\/(\d+)/, "Samsung Internet"],
    [/Firefox\/(\d+)/, "Firefox"], [/FxiOS\/(\d+)/, "Firefox"], [/CriOS\/(\d+)/, "Chrome"],
    [/HeadlessChrome\/(\d+)/, "HeadlessChrome"], [/Chrome\/(\d+)/, "Chrome"],
    [/Version\/(\d+(?:\.\d+)?).*Safari/, "Safari"],
  ];
  const platform = /Android/.test(ua) ? "Android" : /iPhone|iPad/.test(ua) ? "iOS"
    : /Mac OS X/.test(ua) ? "macOS" : /Windows/.test(ua) ? "Windows"
    : /Linux/.test(ua) ? "Linux" : "";
  for (const [pattern, name] of rules) {
    const match = pattern.exec(ua);
    if (match) return `${name} ${match[1]}${platform ? ` on ${platform}` : ""}`;
  }
  return platform ? `a browser on ${platform}` : "a browser";
}

/** A run id that sorts by time as fluidbench.bench.results.new_run_id's do. */
function newRunId() {
  const d = new Date();
  const p = (value, width = 2) => String(value).padStart(width, "0");
  const stamp = `${d.getUTCFullYear()}${p(d.getUTCMonth() + 1)}${p(d.getUTCDate())}T`
                + `${p(d.getUTCHours())}${p(d.getUTCMinutes())}${p(d.getUTCSeconds())}.`
                + `${p(d.getUTCMilliseconds(), 3)}000Z`;
  const tail = Array.from(crypto.getRandomValues(new Uint8Array(3)),
                          (b) => b.toString(16).padStart(2, "0")).join("");
  return `${stamp}-${tail}`;
}

/** The results CSV's timestamp: ISO 8601, UTC, to the second. */
function nowStamp() {
  return `${new Date().toISOString().slice(0, 19)}+00:00`;
}

function plural(count, noun) {
  return `${count} ${count === 1 ? noun : noun.endsWith("ch") ? `${noun}es` : `${noun}s`}`;
}

function roundMs(ms) {
  return Math.max(RESOLUTION_MS, Math.round(ms * 1e6) / 1e6);
}

function fmt(ms) {
  return ms >= 100 ? ms.toFixed(0) : ms.toPrecision(3);
}

function duration(ms) {
  const s = Math.round(ms / 1000);
  if (s < 90) return `${s} s`;
  if (s < 5400) return `${Math.round(s / 60)} min`;
  return `${(s / 3600).toFixed(1)} h`;
}

function oneLine(text) {
  return String(text).replace(/\s+/g, " ").trim();
}

function nextTask() {
  return new Promise((resolve) => setTimeout(resolve, 0));
}

function sleep(ms) {
  return new Promise((resolve) => setTimeout(resolve, ms));
}

main().catch(fail);
