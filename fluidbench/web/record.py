"""The record a browser page replays: what the Python pipeline issued, pass by pass.

The page is not a second implementation of the pipeline.  A job's record is taken while the
native pipeline runs the job's warm-ups and repetitions through :mod:`fluidbench.gl` (the
vertex-shader backend, the one WebGL2 has), so changing a shader or a stage changes both.
The page's executor (``static/executor.js``) knows nothing of SPH: it compiles programs,
makes arrays, and runs the ops below in order.

Format (JSON; ``"format": "fluidbench-record/1"``)::

    {
      "format": "fluidbench-record/1",
      "texWidth": 2048,                  # every array is a texture this wide (or one row of n)
      "host": "...",                     # how the host's work between passes is replayed
      "programs": [                      # GLSL ES 3.00 sources, complete (defines expanded)
        {"name": "density",              #   the shader file (shaders/density.glsl)
         "vertex": "...", "fragment": "..." | null,
         "varyings": ["v_pair", ...],    # transform-feedback outputs, in order ([] to draw)
         "capture": "separate" | "interleaved"}
      ],
      "arrays": [                        # a buffer (what a pass writes) + a texture (what
        {"n": 16384, "components": 1 | 2 | 4, "dtype": "f4" | "i4" | "u4",   #  passes read)
         "width": 2048, "height": 8, "label": "position.front",
         "storage": "f32" | "f16",       # f16: the texture holds half floats (gpu.storage)
         "exact": false}                 # true: a float32 texture of the buffer beside it
      ],
      "textures": [                      # constant textures (the marching-cubes case table)
        {"width": 16, "height": 256, "components": 1, "dtype": "i4", "data": "<base64>"}
      ],
      "frames": [{"width": 640, "height": 480,       # offscreen framebuffers: rgba8 colour
                  "format": "rgba8" | "r32ui"}],     #   + depth, or one uint a texel (a scatter)
      "setup": [op, ...],                # once, untimed (the initial particles)
      "repetitions": [[op, ...], ...],   # the job's warm-ups, then its timed repetitions
      "routines": [[op, ...], ...],      # the cases of choose ops, each distinct list once
      "results": {"pairs": 3, ...},      # arrays holding the final state, by name
      "columns": {"dphi": 0.0029, ...}   # what the native run measured about the work
    }                                    #   (jobs.WORK_COLUMNS): the page's rows have them

Ops (each an object with ``"op"``):

``upload``    ``{"array": i, "data": "<base64>"}``: the array's buffer and texture get the
              bytes (little-endian, n x components values of dtype).
``random_pairs``  ``{"array": i, "n": n, "keys": k}``: fresh input of a sort: element
              s < n is (a key drawn uniformly from 0 .. k-1, s), element s >= n is
              (0xFFFFFFFF, s).  The page draws the keys (a repetition's fresh inputs).
``stage``     ``{"name": "sort" | null}``: the ops up to the next ``stage`` op (or the end of
              the repetition) belong to this stage; the page times each stage with the wall
              clock from a sync point (all earlier GL work finished) to the next.  ``null``
              is untimed work.
``pass``      ``{"program": p, "count": n, "inputs": {"u_pairs": {"array": i} |
              {"array": i, "exact": true} | {"texture": t}}, "outputs": [i, ...],
              "uniforms": {"u_k": ["int", 4]}}``:
              rasteriser off, each input's texture (``exact``: the array's float32 one)
              on a unit and its sampler uniform set to that unit, uniforms set, the
              outputs' buffers bound as transform-feedback buffers (separate: one each,
              in order; interleaved: the first), then
              ``drawArrays(POINTS, 0, count)``.
``sync``      ``{"array": i}``: the array's buffer copied into its texture (a pixel-unpack
              copy; into both, where it has an exact one), as after every pass that wrote it.
``clear``     ``{"frame": f, "colour": [r, g, b, a]}``: colour and depth (1.0) cleared; an
              r32ui frame's texels to r as a uint (``clearBufferuiv``).
``draw``      ``{"program": p, "frame": f, "mode": "TRIANGLES" | "POINTS", "count": n,
              "inputs": {...}, "uniforms": {...}}``: like ``pass`` with the rasteriser on,
              into the frame, depth test on (points take their size from the shader); into
              an r32ui frame (:class:`fluidbench.gl.Scatter`) without a depth test, each point
              writing the uint its fragment shader outputs at the texel it lands on.
``read``      ``{"frame": f, "array": i}``: an r32ui frame into the buffer of an array of its
              width and height, n x 4 u4 (``readPixels`` as RGBA_INTEGER into a pixel-pack
              buffer, on the GPU), the texel's value in x; the ``sync`` op after it copies
              the buffer into the array's texture.  Field reuse's vertex form marks the
              cells a changed particle is or was in this way.
``check``     ``{"clock": i}``: the step control's check: element 0 of the array is (dt, t,
              first bad step, its speed); a first bad step >= 0 stops the job with
              "diverged at step K" (a NaN speed is recorded as -1).
``present``   ``{"frame": f}``: the frame is shown (the page draws it to its canvas).
``choose``    ``{"array": i, "element": e, "took": k,
              "cases": [{"upTo": b, "routine": r}, ...]}``: the host's decision from a
              read-back (:func:`fluidbench.gl.choose`): element e of the integer array's
              buffer is read, and the routine of the first case whose ``upTo`` is at least
              that value runs (``upTo`` rises; a value above the last stops the job).  The
              incremental sort sizes its network by the pairs that moved this way.  A
              routine holds passes and syncs (no ``stage``, ``check``, ``present`` or
              ``choose``), so a choose belongs to the stage around it.  ``took`` is the
              case the native host took, for a test to compare.

The host's own work between passes is replayed as :data:`HOST` says: the native host reads
the step control's clock every 16 steps and before any read-back of the state, and so does the
page at each ``check`` op; the one count it reads inside a step (the vertex-pass incremental
sort's moved pairs) is the ``choose`` op, read by the page at the same place; what the
native host decides from the GPU's numbers (at a check, the walls the fluid can reach before
the next one, from the fluid's box) is in the record as what follows it (the density and
force programs compiled for those walls), while the passes that gave the numbers (the box's
reduction) are replayed as any pass is.

Uniform values are ``[type, value]`` with type one of ``int``, ``uint``, ``float``, ``bool``,
``vec3``, ``ivec2``, ``ivec3``, ``mat4`` (16 floats, column-major).  Texture formats follow the
array: f4 -> R32F / RG32F / RGBA32F (R16F / RG16F / RGBA16F in f16 storage, filled from the float32
buffer: the driver rounds, each its own way, which the page measures and reports as
``halfRounding``), i4 -> R32I ..., u4 -> R32UI ...; filtering NEAREST.
"""

FORMAT = "fluidbench-record/1"

#: A record's ``host``: what the native host did between passes, and how the page replays it.
HOST = ("the step control's check (every 16 steps and before a read-back) is op check: the page "
        "reads the clock there too and stops a run that broke the CFL bound; a count the "
        "native host reads to size the next passes (the incremental sort's moved pairs) is op "
        "choose: the page reads the same element and runs the case it picks; the walls the "
        "native host found the fluid can reach at a check (from the fluid's box, reduced by "
        "passes the page replays) are the density and force programs the record uses after it")

#: The job a source may offer to show the fluid before any measured job: run untimed, never
#: posted.
PREVIEW = "preview"
#: The experiment of the browser's own tuning: whole frames of one point under each
#: combination of what WebGL2 runs (rows in OUT/data/tune.csv); a job marked ``tuned`` is
#: recorded with the fastest (``/api/record?id=JOB&choice=TUNE_JOB``).
TUNE = "tune"
