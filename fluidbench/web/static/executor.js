// The executor: replays a record of what fluidbench/gl.py issued, op by op, and times its
// stages.  The format is fluidbench/web/record.py's ("fluidbench-record/1"); the names are
// gl.py's: a program, an array (a buffer that passes write plus the texture passes read), a
// pass, a sync, a stage.  It knows nothing of what the passes compute.
//
// Everything a repetition touches is made when a record is loaded: GL objects, typed arrays,
// uniform locations, the transform-feedback objects of each set of outputs, and one closure
// per op.  A repetition only calls them, so what it times is the GL work and the calls that
// issue it, never allocation or a garbage collection it caused.

export const FORMAT = "fluidbench-record/1";

/** The record breaks the format: a bug of the recorder or of this executor, never a device's. */
export class RecordError extends Error {}
/** This device cannot run the job (a program it does not compile, a GL error, a run that
 *  diverged): the job's rows say why, and the run goes on. */
export class JobError extends Error {}
/** The GL context is gone: nothing measured since can be trusted. */
export class ContextLost extends Error {
  constructor() {
    super("the WebGL context was lost (the browser took the GPU back); reload the page to run again");
  }
}

// --------------------------------------------------------------------------- the device

/** The renderer's name: the unmasked one where WEBGL_debug_renderer_info gives it. */
export function renderer(gl) {
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
  return printable(String(name || "unknown"));
}

/** A short device name from a renderer string, as the CSV's device column wants it:
 *  "ANGLE (ARM, Mali-G710, OpenGL ES 3.2)" -> "Mali-G710", "Apple GPU" stays. */
export function deviceName(name) {
  for (const soft of ["SwiftShader", "llvmpipe", "lavapipe"]) {
    if (name.toLowerCase().includes(soft.toLowerCase())) return soft;
  }
  let short = name;
  const angle = /^ANGLE \((.*)\)$/.exec(short);
  if (angle) {
    const parts = angle[1].split(", ");
    short = parts.length >= 2 ? parts[1] : parts[0];
  }
  short = short
    .replace(/^ANGLE Metal Renderer:\s*/i, "")
    .replace(/\s*\(0x[0-9a-f]+\)/gi, "")
    .replace(/\s+Direct3D.*$/i, "")
    .replace(/\s*\((TM|R)\)/gi, "")
    .replace(/, or similar$/i, "")
    .trim();
  return printable(short).slice(0, 100) || "unknown";
}

function printable(text) {
  return text.replace(/[^\x20-\x7e\u00a0-\uffff]/g, "").replace(/\s+/g, " ").trim();
}

/** What the pipeline needs of WebGL2, and what this device has.  Returns null when it meets
 *  every limit, else one line naming the first it falls short of. */
export function shortfall(gl) {
  if (!gl) return "this browser has no WebGL2";
  if (typeof gl.getBufferSubData !== "function") return "WebGL2 without getBufferSubData";
  const needs = [
    // every array is a texture TEX_WIDTH = 2048 wide (gl.py)
    ["MAX_TEXTURE_SIZE", 2048],
    // the force pass writes position, velocity and the clock's inputs as separate outputs
    ["MAX_TRANSFORM_FEEDBACK_SEPARATE_ATTRIBS", 3],
    // the force pass reads cell starts, positions, velocities and densities, and in half
    // storage the float32 positions and velocities of its own particle too
    ["MAX_VERTEX_TEXTURE_IMAGE_UNITS", 6],
  ];
  for (const [limit, minimum] of needs) {
    const value = gl.getParameter(gl[limit]);
    if (!(value >= minimum)) return `${limit} is ${value}, the pipeline needs ${minimum}`;
  }
  for (const dtype of ["f4", "i4", "u4"]) {
    for (const components of [1, 2, 4]) {
      const format = textureFormat(gl, dtype, components);
      const texture = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, texture);
      gl.texStorage2D(gl.TEXTURE_2D, 1, format.internal, 1, 1);
      const error = gl.getError();
      gl.deleteTexture(texture);
      if (error !== gl.NO_ERROR) return `no ${format.name} textures (GL error 0x${error.toString(16)})`;
    }
  }
  return null;
}

/** An array's texture format; ``half``: half floats (gpu.storage = "f16"), still filled from
 *  float32 values (the driver converts, with its own rounding: halfRounding). */
function textureFormat(gl, dtype, components, half = false) {
  const bits = { 1: ["R", gl.RED, gl.RED_INTEGER], 2: ["RG", gl.RG, gl.RG_INTEGER],
                 4: ["RGBA", gl.RGBA, gl.RGBA_INTEGER] }[components];
  const kinds = {
    f4: [half ? "16F" : "32F", gl.FLOAT, false, "sampler2D", "float"],
    i4: ["32I", gl.INT, true, "isampler2D", "int"],
    u4: ["32UI", gl.UNSIGNED_INT, true, "usampler2D", "uint"],
  };
  const name = bits[0] + kinds[dtype][0];
  return { name, internal: gl[name], format: kinds[dtype][2] ? bits[2] : bits[1],
           type: kinds[dtype][1], sampler: kinds[dtype][3], scalar: kinds[dtype][4] };
}

// --------------------------------------------------------------------------- the executor

// A pass has no fragment stage; WebGL still links a program with one.
const EMPTY_FRAGMENT = "#version 300 es\nvoid main() {}\n";

// The sync point after a texture copy: one invocation reads texel 0 of the copied texture,
// so reading its 4-byte output back waits for the copy and everything the copy waited for.
const FENCE_VERTEX = (sampler, scalar) => `#version 300 es
precision highp float;
precision highp int;
uniform highp ${sampler} u_source;
out float v_fence;
void main() { v_fence = float(${scalar}(texelFetch(u_source, ivec2(0), 0).x)); }
`;

// How a half texture's texels are read back for halfRounding: one invocation a texel.
const HALF_PROBE_VERTEX = `#version 300 es
precision highp float;
uniform highp sampler2D u_source;
out float v_value;
void main() { v_value = texelFetch(u_source, ivec2(gl_VertexID, 0), 0).x; }
`;
// gl.half_rounding's probe: 1 + 3/4 and 1 + 1/4 of a half float's step there, either sign;
// and kernels.HALF_ROUNDINGS, each as the half steps above 1 it rounds the four to
const HALF_STEP = 2 ** -10;
const HALF_PROBE = [1 + 0.75 * HALF_STEP, -(1 + 0.75 * HALF_STEP), 1 + 0.25 * HALF_STEP,
                    -(1 + 0.25 * HALF_STEP)];
const HALF_ROUNDINGS = { "nearest": [1, 1, 0, 0], "toward zero": [0, 0, 0, 0],
                         "down": [0, 1, 0, 1], "up": [1, 0, 1, 0] };

const UNIFORM_TYPES = ["int", "uint", "float", "bool", "vec3", "ivec2", "ivec3", "mat4"];
const MODES = ["TRIANGLES", "LINES", "POINTS"];

export class Executor {
  constructor(gl) {
    this.gl = gl;
    this.fenceBytes = new Uint8Array(4);
    this.pixel = new Uint8Array(4);
    this.word4 = new Uint32Array(4);  // an integer frame's fence reads one texel
    this.clock = new Float32Array(4);
    this.fenceBuffer = gl.createBuffer();
    gl.bindBuffer(gl.COPY_WRITE_BUFFER, this.fenceBuffer);
    gl.bufferData(gl.COPY_WRITE_BUFFER, 4, gl.DYNAMIC_READ);
    gl.bindBuffer(gl.COPY_WRITE_BUFFER, null);
    this.fenceFeedback = gl.createTransformFeedback();
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, this.fenceFeedback);
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, this.fenceBuffer);
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
    this.fencePrograms = {};
    for (const dtype of ["f4", "i4", "u4"]) {
      const format = textureFormat(gl, dtype, 1);
      const built = this.compile({ vertex: FENCE_VERTEX(format.sampler, format.scalar),
                                   fragment: null, varyings: ["v_fence"], capture: "separate" },
                                 `the ${format.sampler} sync point`);
      this.fencePrograms[dtype] = { program: built.program,
                                    location: gl.getUniformLocation(built.program, "u_source") };
    }
    this.canvasFence = { wait: () => this.readPixel({ framebuffer: null, integer: false }) };
    this.maxInputs = gl.getParameter(gl.MAX_VERTEX_TEXTURE_IMAGE_UNITS);
    // the GPU's own clock, where the browser has it: one TIME_ELAPSED query a stage
    this.timer = gl.getExtension("EXT_disjoint_timer_query_webgl2");
    this.queries = [];  // made at load, as many as a repetition's stages; reused
    this.pendingSlots = new Int32Array(0);  // the stage of each query of the last timed
    this.pending = 0;                         // repetition, and how many it used
    this.record = null;
  }

  // ------------------------------------------------------------------ loading

  /** Make every GL object of the record and compile its ops.  Throws RecordError for a record
   *  that breaks the format, JobError for one this device cannot run. */
  load(record) {
    const gl = this.gl;
    this.release();
    if (!record || record.format !== FORMAT) {
      throw new RecordError(`not a ${FORMAT} record (format ${JSON.stringify(record?.format)})`);
    }
    this.record = record;
    this.programs = [];
    this.arrays = [];
    this.textures = [];
    this.frames = [];
    this.feedbacks = new Map();
    this.last = null;
    const list = (key) => {
      if (!Array.isArray(record[key])) throw new RecordError(`record.${key} is not a list`);
      return record[key];
    };
    try {
      list("programs").forEach((spec, i) => {
        this.programs.push(this.compile(spec, `program ${i}`));
      });
      list("arrays").forEach((spec, i) => this.arrays.push(this.makeArray(spec, i, record.texWidth)));
      list("textures").forEach((spec, i) => this.textures.push(this.makeTexture(spec, i)));
      list("frames").forEach((spec, i) => this.frames.push(this.makeFrame(spec, i)));
      this.stages = [];
      this.chooses = 0;
      // the cases of choose ops, before the ops that name them
      this.routines = [];
      if (record.routines !== undefined && !Array.isArray(record.routines)) {
        throw new RecordError("record.routines is not a list");
      }
      (record.routines ?? []).forEach((ops, r) => {
        if (!Array.isArray(ops)) throw new RecordError(`routines[${r}] is not a list`);
        this.routines.push(ops.map((op, k) => {
          if (["stage", "choose", "check", "present"].includes(op?.op)) {
            throw new RecordError(`routines[${r}][${k}]: an op ${op.op} inside a routine`);
          }
          return this.compileOp(op, `routines[${r}][${k}]`);
        }));
      });
      this.setupOps = list("setup").map((op, k) => this.compileOp(op, `setup[${k}]`));
      this.repetitionOps = list("repetitions").map((ops, r) => {
        if (!Array.isArray(ops)) throw new RecordError(`repetitions[${r}] is not a list`);
        return ops.map((op, k) => this.compileOp(op, `repetitions[${r}][${k}]`));
      });
      // the case each choose op took when last run, in the order the record lists them
      this.chosen = new Int32Array(this.chooses).fill(-1);
      this.ms = new Float64Array(this.stages.length);
      this.gpuMs = new Float64Array(this.stages.length);
      if (this.timer) {
        const most = Math.max(0, ...this.repetitionOps.map(
          (ops) => ops.filter((op) => op.run === undefined && op.stage >= 0).length));
        while (this.queries.length < most) this.queries.push(gl.createQuery());
        if (this.pendingSlots.length < most) this.pendingSlots = new Int32Array(most);
      }
      this.resultArrays = Object.entries(record.results ?? {}).map(
        ([name, index]) => [name, this.array(index, `results.${name}`)]);
      this.sizeCanvas();
      this.checkErrors("making the record's arrays");
    } catch (error) {
      this.release();
      throw error;
    }
  }

  compile(spec, where) {
    const gl = this.gl;
    if (typeof spec?.vertex !== "string") throw new RecordError(`${where}: no vertex source`);
    const varyings = spec.varyings ?? [];
    if (!Array.isArray(varyings)) throw new RecordError(`${where}: varyings is not a list`);
    if (!["separate", "interleaved"].includes(spec.capture ?? "interleaved")) {
      throw new RecordError(`${where}: capture ${JSON.stringify(spec.capture)}`);
    }
    const shader = (type, source, stage) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, source);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS) && !gl.isContextLost()) {
        const log = firstLine(gl.getShaderInfoLog(s));
        gl.deleteShader(s);
        throw new JobError(`${where}: its ${stage} shader does not compile here: ${log}`);
      }
      return s;
    };
    const vertex = shader(gl.VERTEX_SHADER, spec.vertex, "vertex");
    const fragment = shader(gl.FRAGMENT_SHADER, spec.fragment ?? EMPTY_FRAGMENT, "fragment");
    const program = gl.createProgram();
    gl.attachShader(program, vertex);
    gl.attachShader(program, fragment);
    const separate = spec.capture === "separate";
    if (varyings.length) {
      gl.transformFeedbackVaryings(program, varyings,
                                   separate ? gl.SEPARATE_ATTRIBS : gl.INTERLEAVED_ATTRIBS);
    }
    gl.linkProgram(program);
    gl.deleteShader(vertex);
    gl.deleteShader(fragment);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS) && !gl.isContextLost()) {
      const log = firstLine(gl.getProgramInfoLog(program));
      gl.deleteProgram(program);
      throw new JobError(`${where} does not link here: ${log}`);
    }
    return { program, varyings, separate, locations: new Map(), where };
  }

  makeArray(spec, index, texWidth) {
    const gl = this.gl;
    const where = `arrays[${index}]`;
    const { n, components, dtype, width, height } = spec ?? {};
    const storage = spec?.storage ?? "f32";
    const exact = spec?.exact ?? false;
    if (![1, 2, 4].includes(components) || !["f4", "i4", "u4"].includes(dtype)) {
      throw new RecordError(`${where}: components ${components}, dtype ${dtype}`);
    }
    if (!["f32", "f16"].includes(storage) || (storage === "f16" && dtype !== "f4")
        || typeof exact !== "boolean" || (exact && storage !== "f16")) {
      throw new RecordError(`${where}: storage ${JSON.stringify(storage)}, exact `
                            + `${JSON.stringify(exact)} for ${dtype}`);
    }
    if (!isCount(n) || !isCount(width) || !isCount(height) || width * height < n || width < 1
        || height < 1) {
      throw new RecordError(`${where}: ${n} elements do not fit ${width} x ${height}`);
    }
    if (height > 1 && texWidth !== undefined && width !== texWidth) {
      throw new RecordError(`${where}: ${width} wide, the record's arrays are ${texWidth}`);
    }
    const half = storage === "f16";
    const format = textureFormat(gl, dtype, components, half);
    const buffer = gl.createBuffer();
    gl.bindBuffer(gl.COPY_WRITE_BUFFER, buffer);
    // the whole texture's bytes: the copy into the texture reads every texel of its rows
    gl.bufferData(gl.COPY_WRITE_BUFFER, width * height * components * 4, gl.DYNAMIC_COPY);
    gl.bindBuffer(gl.COPY_WRITE_BUFFER, null);
    const texture = this.makeTextureObject(format, width, height);
    // beside a half texture, a float32 one for the passes that read what was written
    const exactTexture = exact
      ? this.makeTextureObject(textureFormat(gl, dtype, components), width, height) : null;
    const array = { index, n, components, dtype, width, height, format, buffer, texture,
                    exactTexture, label: String(spec.label ?? where), bytes: n * components * 4,
                    staging: null };
    array.bufferFence = { wait: () => this.readBuffer(buffer) };
    array.textureFence = { wait: () => this.fenceTexture(array) };
    return array;
  }

  makeTextureObject(format, width, height) {
    const gl = this.gl;
    const texture = gl.createTexture();
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, texture);
    gl.texStorage2D(gl.TEXTURE_2D, 1, format.internal, width, height);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    return texture;
  }

  makeTexture(spec, index) {
    const gl = this.gl;
    const where = `textures[${index}]`;
    const { width, height, components, dtype } = spec ?? {};
    if (![1, 2, 4].includes(components) || !["f4", "i4", "u4"].includes(dtype)
        || !isCount(width) || !isCount(height)) {
      throw new RecordError(`${where}: ${width} x ${height}, ${components} x ${dtype}`);
    }
    const format = textureFormat(gl, dtype, components);
    const bytes = decode(spec.data, width * height * components * 4, where);
    const texture = this.makeTextureObject(format, width, height);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, width, height, format.format, format.type,
                     typedView(bytes, dtype));
    return { texture, width, height };
  }

  /** An offscreen framebuffer: rgba8 colour and depth (drawn and shown), or r32ui colour
   *  alone (gl.py's Scatter: points write one uint each where they land). */
  makeFrame(spec, index) {
    const gl = this.gl;
    const { width, height } = spec ?? {};
    const format = spec?.format ?? "rgba8";
    if (!isCount(width) || !isCount(height) || width < 1 || height < 1
        || !["rgba8", "r32ui"].includes(format)) {
      throw new RecordError(`frames[${index}]: ${width} x ${height} ${JSON.stringify(format)}`);
    }
    const integer = format === "r32ui";
    const colour = gl.createRenderbuffer();
    gl.bindRenderbuffer(gl.RENDERBUFFER, colour);
    gl.renderbufferStorage(gl.RENDERBUFFER, integer ? gl.R32UI : gl.RGBA8, width, height);
    let depth = null;
    if (!integer) {
      depth = gl.createRenderbuffer();
      gl.bindRenderbuffer(gl.RENDERBUFFER, depth);
      gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, width, height);
    }
    const framebuffer = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, framebuffer);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.RENDERBUFFER, colour);
    if (depth) gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, depth);
    const status = gl.checkFramebufferStatus(gl.FRAMEBUFFER);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    if (status !== gl.FRAMEBUFFER_COMPLETE && !gl.isContextLost()) {
      throw new JobError(`frames[${index}] (${width} x ${height} ${format}) is incomplete here`);
    }
    const frame = { framebuffer, colour, depth, width, height, integer };
    frame.fence = { wait: () => this.readPixel(frame) };
    return frame;
  }

  /** The canvas takes the size of the first frame the record presents. */
  sizeCanvas() {
    for (const ops of [this.record.setup, ...this.record.repetitions]) {
      const present = ops.find((op) => op.op === "present");
      if (present) {
        const frame = this.frames[present.frame];
        const canvas = this.gl.canvas;
        if (canvas.width !== frame.width || canvas.height !== frame.height) {
          canvas.width = frame.width;
          canvas.height = frame.height;
        }
        return;
      }
    }
  }

  // ------------------------------------------------------------------ ops

  compileOp(op, where) {
    const kind = op?.op;
    const compilers = {
      upload: () => this.compileUpload(op, where),
      random_pairs: () => this.compileRandomPairs(op, where),
      stage: () => this.compileStage(op, where),
      pass: () => this.compilePass(op, where),
      sync: () => {
        const array = this.array(op.array, where);
        return { run: () => this.copy(array) };
      },
      clear: () => this.compileClear(op, where),
      draw: () => this.compileDraw(op, where),
      check: () => this.compileCheck(op, where),
      present: () => {
        const frame = this.frameOf(op.frame, where);
        if (frame.integer) throw new RecordError(`${where}: present an r32ui frame`);
        return { run: () => this.present(frame) };
      },
      choose: () => this.compileChoose(op, where),
      read: () => this.compileRead(op, where),
    };
    if (!Object.hasOwn(compilers, kind)) {
      throw new RecordError(`${where}: unknown op ${JSON.stringify(kind)}`);
    }
    return compilers[kind]();
  }

  compileStage(op, where) {
    if (op.name === null) return { stage: -1 };
    if (typeof op.name !== "string" || !op.name) {
      throw new RecordError(`${where}: stage name ${JSON.stringify(op.name)}`);
    }
    let slot = this.stages.indexOf(op.name);
    if (slot < 0) slot = this.stages.push(op.name) - 1;
    return { stage: slot };
  }

  compileUpload(op, where) {
    const gl = this.gl;
    const array = this.array(op.array, where);
    const bytes = decode(op.data, array.bytes, where);
    return { run: () => {
      gl.bindBuffer(gl.COPY_WRITE_BUFFER, array.buffer);
      gl.bufferSubData(gl.COPY_WRITE_BUFFER, 0, bytes);
      gl.bindBuffer(gl.COPY_WRITE_BUFFER, null);
      this.copy(array);
    } };
  }

  compileRandomPairs(op, where) {
    const gl = this.gl;
    const array = this.array(op.array, where);
    const { n, keys } = op;
    if (array.components !== 2 || array.dtype === "f4") {
      throw new RecordError(`${where}: random_pairs into ${array.label}, not an array of pairs`);
    }
    if (!isCount(n) || n > array.n || !isCount(keys) || keys < 1 || keys > 2 ** 32) {
      throw new RecordError(`${where}: random_pairs n ${n}, keys ${keys} (array of ${array.n})`);
    }
    array.staging ??= new Uint32Array(array.n * 2);
    const pairs = array.staging;
    const total = array.n;
    return { run: () => {
      for (let s = 0; s < n; s++) {
        pairs[2 * s] = Math.floor(Math.random() * keys);
        pairs[2 * s + 1] = s;
      }
      for (let s = n; s < total; s++) {
        pairs[2 * s] = 0xffffffff;
        pairs[2 * s + 1] = s;
      }
      gl.bindBuffer(gl.COPY_WRITE_BUFFER, array.buffer);
      gl.bufferSubData(gl.COPY_WRITE_BUFFER, 0, pairs);
      gl.bindBuffer(gl.COPY_WRITE_BUFFER, null);
      this.copy(array);
    } };
  }

  compilePass(op, where) {
    const gl = this.gl;
    const program = this.programOf(op.program, where);
    const count = this.count(op.count, where);
    const bind = this.binder(program, op, where);
    if (!Array.isArray(op.outputs) || op.outputs.length < 1) {
      throw new RecordError(`${where}: a pass needs outputs`);
    }
    const outputs = op.outputs.map((i) => this.array(i, `${where}.outputs`));
    if (program.separate ? outputs.length !== program.varyings.length
                         : program.varyings.length < 1) {
      throw new RecordError(`${where}: ${outputs.length} outputs for ${program.where}'s `
                            + `${program.varyings.length} ${program.separate ? "separate" : "interleaved"} varyings`);
    }
    for (const out of outputs) {
      if (count > out.width * out.height) {
        throw new RecordError(`${where}: ${count} invocations write ${out.label}, which holds `
                              + `${out.width * out.height}`);
      }
    }
    const feedback = this.feedback(program.separate ? outputs : outputs.slice(0, 1));
    const fence = outputs[0].bufferFence;
    return { run: () => {
      bind();
      gl.enable(gl.RASTERIZER_DISCARD);
      gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, feedback);
      gl.beginTransformFeedback(gl.POINTS);
      gl.drawArrays(gl.POINTS, 0, count);
      gl.endTransformFeedback();
      gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
      gl.disable(gl.RASTERIZER_DISCARD);
      this.last = fence;
    } };
  }

  compileDraw(op, where) {
    const gl = this.gl;
    const program = this.programOf(op.program, where);
    const frame = this.frameOf(op.frame, where);
    const count = this.count(op.count, where);
    if (!MODES.includes(op.mode)) throw new RecordError(`${where}: mode ${JSON.stringify(op.mode)}`);
    const mode = gl[op.mode];
    const bind = this.binder(program, op, where);
    const depth = !frame.integer;  // a scatter has no depth to test
    return { run: () => {
      gl.bindFramebuffer(gl.FRAMEBUFFER, frame.framebuffer);
      gl.viewport(0, 0, frame.width, frame.height);
      if (depth) gl.enable(gl.DEPTH_TEST);
      bind();
      gl.drawArrays(mode, 0, count);
      if (depth) gl.disable(gl.DEPTH_TEST);
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      this.last = frame.fence;
    } };
  }

  /** The read op: an r32ui frame into an (n, 4) uint array of its size, on the GPU (a
   *  pixel-pack read into the array's buffer, RGBA_INTEGER as every WebGL2 device reads an
   *  integer framebuffer); the sync op after it fills the array's texture. */
  compileRead(op, where) {
    const gl = this.gl;
    const frame = this.frameOf(op.frame, where);
    const array = this.array(op.array, where);
    if (!frame.integer || array.dtype !== "u4" || array.components !== 4
        || array.width !== frame.width || array.height !== frame.height) {
      throw new RecordError(`${where}: read ${frame.integer ? "an r32ui" : "an rgba8"} frame `
                            + `${frame.width} x ${frame.height} into ${array.label} `
                            + `(${array.width} x ${array.height}, ${array.components} x ${array.dtype})`);
    }
    return { run: () => {
      gl.bindFramebuffer(gl.READ_FRAMEBUFFER, frame.framebuffer);
      gl.bindBuffer(gl.PIXEL_PACK_BUFFER, array.buffer);
      gl.readPixels(0, 0, frame.width, frame.height, gl.RGBA_INTEGER, gl.UNSIGNED_INT, 0);
      gl.bindBuffer(gl.PIXEL_PACK_BUFFER, null);
      gl.bindFramebuffer(gl.READ_FRAMEBUFFER, null);
      this.last = array.bufferFence;
    } };
  }

  compileClear(op, where) {
    const gl = this.gl;
    const frame = this.frameOf(op.frame, where);
    const colour = op.colour;
    if (!Array.isArray(colour) || colour.length !== 4 || !colour.every(Number.isFinite)) {
      throw new RecordError(`${where}: colour ${JSON.stringify(colour)}`);
    }
    const [r, g, b, a] = colour;
    if (frame.integer) {  // glClear leaves an integer buffer undefined: clearBufferuiv
      const value = new Uint32Array(colour);
      return { run: () => {
        gl.bindFramebuffer(gl.FRAMEBUFFER, frame.framebuffer);
        gl.clearBufferuiv(gl.COLOR, 0, value);
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
        this.last = frame.fence;
      } };
    }
    return { run: () => {
      gl.bindFramebuffer(gl.FRAMEBUFFER, frame.framebuffer);
      gl.viewport(0, 0, frame.width, frame.height);
      gl.clearColor(r, g, b, a);
      gl.clearDepth(1.0);
      gl.depthMask(true);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      this.last = frame.fence;
    } };
  }

  compileCheck(op, where) {
    const gl = this.gl;
    const array = this.array(op.clock, where);
    if (array.dtype !== "f4" || array.components !== 4) {
      throw new RecordError(`${where}: the clock ${array.label} is not one float vec4`);
    }
    const clock = this.clock;
    return { run: () => {
      gl.bindBuffer(gl.COPY_READ_BUFFER, array.buffer);
      gl.getBufferSubData(gl.COPY_READ_BUFFER, 0, clock);
      gl.bindBuffer(gl.COPY_READ_BUFFER, null);
      // (dt, t, first bad step, its speed); a NaN speed is recorded as -1
      if (clock[2] >= 0) {
        const speed = clock[3] < 0 ? "not finite" : `${clock[3].toPrecision(4)}`;
        throw new JobError(`diverged at step ${Math.trunc(clock[2])} (max speed ${speed})`);
      }
    } };
  }

  /** The host's decision from a read-back (gl.py's choose): one element of an integer
   *  array read from its buffer, then the routine of the first case whose upTo is at least
   *  that value.  The read waits for the GPU, as the native host's does. */
  compileChoose(op, where) {
    const gl = this.gl;
    const array = this.array(op.array, where);
    if (array.dtype === "f4") throw new RecordError(`${where}: choose reads ${array.label}, a float array`);
    const element = this.count(op.element, where);
    if (element >= array.n) throw new RecordError(`${where}: element ${element} of ${array.label} (${array.n})`);
    if (!Array.isArray(op.cases) || op.cases.length < 1) throw new RecordError(`${where}: no cases`);
    const bounds = new Float64Array(op.cases.length);
    const bodies = op.cases.map((c, k) => {
      const upTo = c?.upTo;
      if (!isCount(upTo) || (k > 0 && upTo <= bounds[k - 1])) {
        throw new RecordError(`${where}: cases[${k}].upTo ${JSON.stringify(upTo)} does not rise`);
      }
      bounds[k] = upTo;
      return this.item(this.routines, c.routine, "routine", `${where}.cases[${k}]`);
    });
    const word = array.dtype === "i4" ? new Int32Array(1) : new Uint32Array(1);
    const offset = element * array.components * 4;
    const slot = this.chooses++;
    return { run: () => {
      gl.bindBuffer(gl.COPY_READ_BUFFER, array.buffer);
      gl.getBufferSubData(gl.COPY_READ_BUFFER, offset, word);
      gl.bindBuffer(gl.COPY_READ_BUFFER, null);
      const value = word[0];
      let k = 0;
      while (k < bounds.length && value > bounds[k]) k++;
      if (k === bounds.length) {
        throw new JobError(`read ${value} from ${array.label}, above every case (${bounds[k - 1]})`);
      }
      this.chosen[slot] = k;
      const body = bodies[k];
      for (let i = 0; i < body.length; i++) body[i].run();
    } };
  }

  /** A closure that puts the op's inputs on texture units, their samplers on those units and
   *  its uniforms in place, every location resolved now. */
  binder(program, op, where) {
    const gl = this.gl;
    const inputs = Object.entries(op.inputs ?? {}).map(([name, input], unit) => {
      let texture;
      if (input && "array" in input) {
        const array = this.array(input.array, `${where}.inputs.${name}`);
        if (input.exact !== undefined && typeof input.exact !== "boolean") {
          throw new RecordError(`${where}: input ${name}'s exact ${JSON.stringify(input.exact)}`);
        }
        texture = input.exact ? array.exactTexture : array.texture;
        if (!texture) throw new RecordError(`${where}: input ${name} reads ${array.label}'s float32 texture, which it has not`);
      } else if (input && "texture" in input) texture = this.textureOf(input.texture, `${where}.inputs.${name}`).texture;
      else throw new RecordError(`${where}: input ${name} names neither an array nor a texture`);
      return { unit, texture, location: this.location(program, name) };
    });
    if (inputs.length > this.maxInputs) {
      throw new JobError(`${where}: ${inputs.length} inputs, this device reads ${this.maxInputs} a pass`);
    }
    const setters = Object.entries(op.uniforms ?? {}).map(
      ([name, value]) => this.setter(program, name, value, `${where}.uniforms.${name}`));
    const handle = program.program;
    return () => {
      gl.useProgram(handle);
      for (let k = 0; k < inputs.length; k++) {
        const input = inputs[k];
        gl.activeTexture(gl.TEXTURE0 + input.unit);
        gl.bindTexture(gl.TEXTURE_2D, input.texture);
        gl.uniform1i(input.location, input.unit);
      }
      for (let k = 0; k < setters.length; k++) setters[k]();
    };
  }

  setter(program, name, value, where) {
    const gl = this.gl;
    if (!Array.isArray(value) || value.length !== 2 || !UNIFORM_TYPES.includes(value[0])) {
      throw new RecordError(`${where}: ${JSON.stringify(value)} is not [type, value]`);
    }
    const [type, v] = value;
    const location = this.location(program, name);
    const numbers = (length, Kind) => {
      if (!Array.isArray(v) || v.length !== length || !v.every(Number.isFinite)) {
        throw new RecordError(`${where}: ${type} needs ${length} numbers`);
      }
      return new Kind(v);
    };
    const scalar = () => {
      if (!Number.isFinite(v)) throw new RecordError(`${where}: ${JSON.stringify(v)}`);
      return v;
    };
    switch (type) {
      case "int": { const x = scalar(); return () => gl.uniform1i(location, x); }
      case "uint": { const x = scalar(); return () => gl.uniform1ui(location, x); }
      case "float": { const x = scalar(); return () => gl.uniform1f(location, x); }
      case "bool": {
        if (typeof v !== "boolean" && !Number.isFinite(v)) throw new RecordError(`${where}: ${v}`);
        const x = v ? 1 : 0;
        return () => gl.uniform1i(location, x);
      }
      case "vec3": { const x = numbers(3, Float32Array); return () => gl.uniform3fv(location, x); }
      case "ivec2": { const x = numbers(2, Int32Array); return () => gl.uniform2iv(location, x); }
      case "ivec3": { const x = numbers(3, Int32Array); return () => gl.uniform3iv(location, x); }
      default: { // mat4, column-major as GL takes it
        const x = numbers(16, Float32Array);
        return () => gl.uniformMatrix4fv(location, false, x);
      }
    }
  }

  /** A uniform's location, resolved once per program; null for one the compiler removed,
   *  which GL ignores as gl.py skips it. */
  location(program, name) {
    if (!program.locations.has(name)) {
      program.locations.set(name, this.gl.getUniformLocation(program.program, name));
    }
    return program.locations.get(name);
  }

  /** One transform-feedback object per list of outputs, made once: a pass binds it whole. */
  feedback(outputs) {
    const gl = this.gl;
    const key = outputs.map((a) => a.index).join(",");
    if (!this.feedbacks.has(key)) {
      const feedback = gl.createTransformFeedback();
      gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, feedback);
      outputs.forEach((a, k) => gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, k, a.buffer));
      gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
      this.feedbacks.set(key, feedback);
    }
    return this.feedbacks.get(key);
  }

  array(index, where) { return this.item(this.arrays, index, "array", where); }
  programOf(index, where) { return this.item(this.programs, index, "program", where); }
  textureOf(index, where) { return this.item(this.textures, index, "texture", where); }
  frameOf(index, where) { return this.item(this.frames, index, "frame", where); }

  item(list, index, kind, where) {
    if (!Number.isInteger(index) || index < 0 || index >= list.length) {
      throw new RecordError(`${where}: ${kind} ${JSON.stringify(index)} of ${list.length}`);
    }
    return list[index];
  }

  count(value, where) {
    if (!isCount(value)) throw new RecordError(`${where}: count ${JSON.stringify(value)}`);
    return value;
  }

  // ------------------------------------------------------------------ GL work

  /** The sync op: the array's buffer copied into its texture on the GPU (gl.py's sync). */
  copy(array) {
    const gl = this.gl;
    const f = array.format;
    gl.bindBuffer(gl.PIXEL_UNPACK_BUFFER, array.buffer);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, array.texture);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, array.width, array.height, f.format, f.type, 0);
    if (array.exactTexture) {
      gl.bindTexture(gl.TEXTURE_2D, array.exactTexture);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, array.width, array.height, f.format, f.type, 0);
    }
    gl.bindBuffer(gl.PIXEL_UNPACK_BUFFER, null);
    this.last = array.textureFence;
  }

  present(frame) {
    const gl = this.gl;
    const canvas = gl.canvas;
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, frame.framebuffer);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
    gl.blitFramebuffer(0, 0, frame.width, frame.height, 0, 0, canvas.width, canvas.height,
                       gl.COLOR_BUFFER_BIT, gl.NEAREST);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    this.last = this.canvasFence;
  }

  readBuffer(buffer) {
    const gl = this.gl;
    gl.bindBuffer(gl.COPY_READ_BUFFER, buffer);
    gl.getBufferSubData(gl.COPY_READ_BUFFER, 0, this.fenceBytes);
    gl.bindBuffer(gl.COPY_READ_BUFFER, null);
  }

  readPixel(frame) {
    const gl = this.gl;
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, frame.framebuffer);
    if (frame.integer) gl.readPixels(0, 0, 1, 1, gl.RGBA_INTEGER, gl.UNSIGNED_INT, this.word4);
    else gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, this.pixel);
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, null);
  }

  fenceTexture(array) {
    const gl = this.gl;
    const fence = this.fencePrograms[array.dtype];
    gl.useProgram(fence.program);
    gl.activeTexture(gl.TEXTURE0);
    // the texture the copy filled last (copy() fills a half texture's float32 twin second)
    gl.bindTexture(gl.TEXTURE_2D, array.exactTexture ?? array.texture);
    gl.uniform1i(fence.location, 0);
    gl.enable(gl.RASTERIZER_DISCARD);
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, this.fenceFeedback);
    gl.beginTransformFeedback(gl.POINTS);
    gl.drawArrays(gl.POINTS, 0, 1);
    gl.endTransformFeedback();
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
    gl.disable(gl.RASTERIZER_DISCARD);
    this.readBuffer(this.fenceBuffer);
  }

  /** A sync point: returns once all GL work issued so far has finished, by reading back a
   *  few bytes of what was written last (a pass's output, a copied texture, a frame). */
  finish() {
    if (this.last !== null) {
      this.last.wait();
      this.last = null; // nothing is outstanding until the next op writes
    }
  }

  // ------------------------------------------------------------------ running

  get repetitions() { return this.repetitionOps.length; }

  setup() {
    for (const op of this.setupOps) if (op.run) op.run();
    this.finish();
    this.checkErrors("setup");
  }

  /** Run repetition ``index``: returns the milliseconds of each stage (``this.stages`` names
   *  the slots), each timed from a sync point to the next; ``this.total`` is the whole
   *  repetition's, sync point to sync point. */
  run(index, gpu = false) {
    const gl = this.gl;
    const ops = this.repetitionOps[index];
    const ms = this.ms;
    const timer = gpu ? this.timer : null;
    ms.fill(0);
    this.pending = 0;
    this.finish();
    const start = performance.now();
    let slot = -1;
    let since = start;
    for (let k = 0; k < ops.length; k++) {
      const op = ops[k];
      if (op.run !== undefined) {
        op.run();
      } else {
        // a stage boundary: one sync point ends the stage before and starts the next
        if (slot >= 0 || op.stage >= 0) {
          if (timer && slot >= 0) gl.endQuery(timer.TIME_ELAPSED_EXT);
          this.finish();
          const now = performance.now();
          if (slot >= 0) ms[slot] += now - since;
          since = now;
          if (timer && op.stage >= 0) {
            this.pendingSlots[this.pending] = op.stage;
            gl.beginQuery(timer.TIME_ELAPSED_EXT, this.queries[this.pending++]);
          }
        }
        slot = op.stage;
      }
    }
    if (timer && slot >= 0) gl.endQuery(timer.TIME_ELAPSED_EXT);
    this.finish();
    const end = performance.now();
    if (slot >= 0) ms[slot] += end - since;
    this.total = end - start;
    this.checkErrors(`repetition ${index}`);
    return ms;
  }

  /** The GPU's time of each stage of the last repetition run with ``gpu``, in ms (slots as
   *  ``run``'s), or null where the browser gives none: no timer, a reading not yet
   *  available, or a disjoint event (the GPU's clock was interrupted) since.  WebGL makes a
   *  query's result available only after the page returns to its event loop. */
  gpuTimes() {
    const gl = this.gl;
    const timer = this.timer;
    if (!timer || this.pending === 0) return null;
    const disjoint = gl.getParameter(timer.GPU_DISJOINT_EXT);
    const ms = this.gpuMs;
    ms.fill(0);
    for (let k = 0; k < this.pending; k++) {
      const query = this.queries[k];
      if (!gl.getQueryParameter(query, gl.QUERY_RESULT_AVAILABLE)) return null;
      ms[this.pendingSlots[k]] += gl.getQueryParameter(query, gl.QUERY_RESULT) / 1e6;
    }
    this.pending = 0;
    return disjoint ? null : ms;
  }

  /** :meth:`gpuTimes`, waiting up to about 100 ms for the readings to arrive (the event
   *  loop turns in between); null where none came. */
  async gpuTimesSoon() {
    let times = this.gpuTimes();
    for (let tries = 0; times === null && this.pending > 0 && tries < 20; tries++) {
      await new Promise((resolve) => setTimeout(resolve, tries ? 5 : 0));
      times = this.gpuTimes();
    }
    return times;
  }

  checkErrors(when) {
    const gl = this.gl;
    if (gl.isContextLost()) throw new ContextLost();
    const error = gl.getError();
    if (error !== gl.NO_ERROR) {
      const names = { [gl.INVALID_ENUM]: "INVALID_ENUM", [gl.INVALID_VALUE]: "INVALID_VALUE",
                      [gl.INVALID_OPERATION]: "INVALID_OPERATION", [gl.OUT_OF_MEMORY]: "OUT_OF_MEMORY",
                      [gl.INVALID_FRAMEBUFFER_OPERATION]: "INVALID_FRAMEBUFFER_OPERATION" };
      throw new JobError(`GL error ${names[error] ?? `0x${error.toString(16)}`} in ${when}`);
    }
  }

  /** The record's results arrays, read back from their buffers: {name: Uint8Array}. */
  results() {
    const gl = this.gl;
    const out = {};
    for (const [name, array] of this.resultArrays) {
      const bytes = new Uint8Array(array.bytes);
      gl.bindBuffer(gl.COPY_READ_BUFFER, array.buffer);
      gl.getBufferSubData(gl.COPY_READ_BUFFER, 0, bytes);
      gl.bindBuffer(gl.COPY_READ_BUFFER, null);
      out[name] = bytes;
    }
    return out;
  }

  /** An array's buffer and its textures deleted. */
  deleteArray(array) {
    const gl = this.gl;
    gl.deleteBuffer(array.buffer);
    gl.deleteTexture(array.texture);
    if (array.exactTexture) gl.deleteTexture(array.exactTexture);
  }

  /** How this device rounds float32 to half floats when a buffer is copied into a half
   *  texture, for 1, 2 and 4 channels (gl.half_rounding's probe, through the same copy as
   *  a sync op): {1: "nearest", ...}, or "unknown" for a rounding the reference does not
   *  know.  The float64 reference of a half-storage step needs it. */
  halfRounding() {
    const gl = this.gl;
    const probe = this.probe ??= this.compile({ vertex: HALF_PROBE_VERTEX, fragment: null,
                                                varyings: ["v_value"], capture: "separate" },
                                              "the half-float probe");
    const out = gl.createBuffer();
    gl.bindBuffer(gl.COPY_WRITE_BUFFER, out);
    gl.bufferData(gl.COPY_WRITE_BUFFER, 4 * HALF_PROBE.length, gl.DYNAMIC_READ);
    gl.bindBuffer(gl.COPY_WRITE_BUFFER, null);
    const feedback = gl.createTransformFeedback();
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, feedback);
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, out);
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
    const got = new Float32Array(HALF_PROBE.length);
    const modes = {};
    for (const components of [1, 2, 4]) {
      const array = this.makeArray({ n: HALF_PROBE.length, components, dtype: "f4",
                                     width: HALF_PROBE.length, height: 1, storage: "f16" },
                                   -1);
      const values = new Float32Array(HALF_PROBE.length * components);
      HALF_PROBE.forEach((v, k) => values.fill(v, k * components, (k + 1) * components));
      gl.bindBuffer(gl.COPY_WRITE_BUFFER, array.buffer);
      gl.bufferSubData(gl.COPY_WRITE_BUFFER, 0, values);
      gl.bindBuffer(gl.COPY_WRITE_BUFFER, null);
      this.copy(array);
      gl.useProgram(probe.program);
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, array.texture);
      gl.uniform1i(this.location(probe, "u_source"), 0);
      gl.enable(gl.RASTERIZER_DISCARD);
      gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, feedback);
      gl.beginTransformFeedback(gl.POINTS);
      gl.drawArrays(gl.POINTS, 0, HALF_PROBE.length);
      gl.endTransformFeedback();
      gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
      gl.disable(gl.RASTERIZER_DISCARD);
      gl.bindBuffer(gl.COPY_READ_BUFFER, out);
      gl.getBufferSubData(gl.COPY_READ_BUFFER, 0, got);
      gl.bindBuffer(gl.COPY_READ_BUFFER, null);
      this.deleteArray(array);
      const matches = ([, steps]) => steps.every(
        (k, i) => got[i] === Math.sign(HALF_PROBE[i]) * (1 + k * HALF_STEP));
      modes[components] = Object.entries(HALF_ROUNDINGS).find(matches)?.[0] ?? "unknown";
    }
    this.last = null;
    gl.deleteTransformFeedback(feedback);
    gl.deleteBuffer(out);
    return modes;
  }

  /** Every GL object of the loaded record deleted (the executor's own sync point stays). */
  release() {
    const gl = this.gl;
    if (this.record === null) return;
    for (const feedback of this.feedbacks.values()) gl.deleteTransformFeedback(feedback);
    for (const p of this.programs) gl.deleteProgram(p.program);
    for (const a of this.arrays) this.deleteArray(a);
    for (const t of this.textures) gl.deleteTexture(t.texture);
    for (const f of this.frames) {
      gl.deleteFramebuffer(f.framebuffer);
      gl.deleteRenderbuffer(f.colour);
      if (f.depth) gl.deleteRenderbuffer(f.depth);
    }
    this.pending = 0;  // the queries stay, for the next record
    this.record = null;
    this.programs = this.arrays = this.textures = this.frames = this.routines = [];
    this.feedbacks = new Map();
    this.last = null;
  }
}

// --------------------------------------------------------------------------- its own cost

/** A record of one pass over one element and its copy, ``repeats`` times, each its own
 *  stage: what the executor costs a pass when the pass itself costs nothing. */
export function overheadRecord(repeats, n = 1, work = 0) {
  const vertex = `#version 300 es
precision highp float;
uniform highp sampler2D u_in;
out float v_out;
void main() {
  float x = texelFetch(u_in, ivec2(0), 0).x + float(gl_VertexID);
  for (int k = 0; k < ${work}; k++) x = sin(x) * 0.5 + cos(x * 1.3);
  v_out = x + 1.0;
}
`;
  const one = { n: 1, components: 1, dtype: "f4", width: 1, height: 1 };
  const many = { n, components: 1, dtype: "f4", width: Math.min(n, 2048),
                 height: Math.ceil(n / 2048) };
  const zero = btoa("\0\0\0\0");
  const pass = { op: "pass", program: 0, count: n, inputs: { u_in: { array: 0 } }, outputs: [1],
                 uniforms: {} };
  const repetition = [{ op: "stage", name: "pass" }, pass, { op: "sync", array: 1 }];
  return {
    format: FORMAT, texWidth: 2048,
    programs: [{ vertex, fragment: null, varyings: ["v_out"], capture: "separate" }],
    arrays: [{ ...one, label: "in" }, { ...many, label: "out" }],
    textures: [], frames: [],
    setup: [{ op: "upload", array: 0, data: zero }],
    repetitions: Array.from({ length: repeats }, () => repetition),
    results: {},
  };
}

/** The executor's own cost of one pass, in ms: the median of one-element passes, each with
 *  its copy and its sync point, timed alone (after a few warm-ups). */
export function measureOverhead(executor, warmup = 5, repeats = 40) {
  executor.load(overheadRecord(warmup + repeats));
  try {
    executor.setup();
    const samples = [];
    for (let r = 0; r < warmup + repeats; r++) {
      const ms = executor.run(r);
      if (r >= warmup) samples.push(ms[0]);
    }
    return median(samples);
  } finally {
    executor.release();
  }
}

/** Renderers that run on the CPU: their timer queries are not a GPU's clock (the native
 *  side's rule, fluidbench/gl.py's clock_kind, names the same kind of renderer). */
const SOFTWARE = ["swiftshader", "llvmpipe", "softpipe", "swrast", "lavapipe", "basic render"];

/** Which clock this device's rows use, and why: ``{clock: "gpu" | "wall", why, ratio}``.
 *  ``gpu`` only where EXT_disjoint_timer_query_webgl2 exists, the renderer is not a
 *  software one (unless ``force``, which tests the path there), and a calibration pass
 *  (a heavy pass over 512K elements, timed both ways) reads within a factor of four of the
 *  wall clock, the native side's rule. */
export async function chooseClock(executor, renderer, force = false, warmup = 2, repeats = 5) {
  if (!executor.timer) return { clock: "wall", why: "no EXT_disjoint_timer_query_webgl2" };
  const name = String(renderer).toLowerCase();
  if (!force && SOFTWARE.some((soft) => name.includes(soft))) {
    return { clock: "wall", why: "a software renderer (its timer is not a GPU's)" };
  }
  executor.load(overheadRecord(warmup + repeats, 1 << 19, 8));
  try {
    executor.setup();
    const ratios = [];
    for (let r = 0; r < warmup + repeats; r++) {
      const wall = executor.run(r, true)[0];
      const gpu = await executor.gpuTimesSoon();
      if (r >= warmup && gpu !== null && wall > 0) ratios.push(gpu[0] / wall);
    }
    if (ratios.length < repeats) {
      return { clock: "wall", why: "the timer query gave no reading (or a disjoint one)" };
    }
    const ratio = median(ratios);
    if (ratio > 0.25 && ratio < 4) return { clock: "gpu", why: "calibrated", ratio };
    return { clock: "wall", why: `the timer query read x${ratio.toPrecision(3)} the wall `
                                 + "clock on a calibration pass (outside x0.25 .. x4)", ratio };
  } finally {
    executor.release();
  }
}

// --------------------------------------------------------------------------- helpers

export function median(values) {
  const sorted = [...values].sort((a, b) => a - b);
  const mid = sorted.length >> 1;
  return sorted.length % 2 ? sorted[mid] : 0.5 * (sorted[mid - 1] + sorted[mid]);
}

function isCount(value) {
  return Number.isInteger(value) && value >= 0;
}

function firstLine(text) {
  return String(text ?? "").split("\n").map((s) => s.trim()).find(Boolean) ?? "(no log)";
}

/** Base64 to bytes, checked against the size the record promises. */
function decode(text, size, where) {
  if (typeof text !== "string") throw new RecordError(`${where}: data is not base64 text`);
  let binary;
  try {
    binary = atob(text);
  } catch {
    throw new RecordError(`${where}: data is not base64`);
  }
  if (binary.length !== size) {
    throw new RecordError(`${where}: ${binary.length} bytes of data, the array holds ${size}`);
  }
  const bytes = new Uint8Array(size);
  for (let i = 0; i < size; i++) bytes[i] = binary.charCodeAt(i);
  return bytes;
}

function typedView(bytes, dtype) {
  const Kind = { f4: Float32Array, i4: Int32Array, u4: Uint32Array }[dtype];
  return new Kind(bytes.buffer, bytes.byteOffset, bytes.byteLength / 4);
}

/** Bytes to base64, in chunks (a long array would overflow fromCharCode's arguments). */
export function encode(bytes) {
  let binary = "";
  for (let i = 0; i < bytes.length; i += 0x8000) {
    binary += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  }
  return btoa(binary);
}
