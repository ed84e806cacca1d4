// The batched observation renderer: one compute dispatch ray-casts every pixel of every arena
// and writes packed u8 grey values straight into the readback buffer, frame-major, row-major,
// with no atlas and no row padding (frame i starts at byte i * height * width).
//
// One invocation per u32 word of the output: 4 consecutive bytes, which may straddle a row or
// a frame boundary. The camera never pitches or rolls, so all rays of a pixel column lie in one
// vertical plane and cross the same trees and wall: the CPU turns each tree a column's plane
// cuts into spans of rows with a depth and a grey level (sim/src/render/columns.rs). A pixel
// picks the nearest span covering its row, against the ground plane (grass from a tileable
// texture), the target sphere and the sky.

struct Globals {
    width: u32,
    height: u32,
    arena_count: u32,
    total_bytes: u32,
    groups_per_row: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    // The scene: `SceneUniforms` in sim/src/render/prepare.rs, field for field (each
    // vec3 takes a 16-byte slot whose last word is the scalar after it).
    tan_h: f32,
    tan_v: f32,
    near: f32,
    far: f32,
    sun: vec3<f32>,
    sun_intensity: f32,
    // wall planes: min x, max x, min z, max z
    walls: vec4<f32>,
    wall_height: f32,
    ambient: f32,
    fog_density: f32,
    clutter_strength: f32,
    contrast_strength: f32,
    rdk_strength: f32,
    rdk_coherence: f32,
    rdk_density: f32,
    fog_centre: vec3<f32>,
    fog_strength: f32,
    fog_half: vec3<f32>,
    seconds_per_decision: f32,
    fog_grey: f32,
    fog_puff_frequency: f32,
    fog_drift: f32,
    // 1: contrast keeps a ground plane, 0: it does not
    contrast_keeps_ground: f32,
    // contrast's mod at noise 0 and at noise 1
    contrast_mod: vec2<f32>,
    // contrast's noise cell width and height in pixels
    contrast_cell: vec2<f32>,
    contrast_frames_per_second: f32,
    distance_fog_start: f32,
    distance_fog_end: f32,
    distance_fog_grey: f32,
    // the target's colour, smoothness, reflected grey, unused
    target_material: vec4<f32>,
};

struct Arena {
    // `ArenaUniforms` in sim/src/render/prepare.rs, field for field (`target` is a
    // reserved word in WGSL: `target_centre` here).
    eye: vec3<f32>,
    forward_x: f32,
    target_centre: vec3<f32>,
    target_radius: f32,
    start: vec3<f32>,
    forward_z: f32,
    condition: u32,
    decisions: u32,
    seed: u32,
    _pad: u32,
};


@group(0) @binding(0) var<uniform> globals: Globals;
@group(0) @binding(1) var<storage, read> arenas: array<Arena>;
@group(0) @binding(2) var<storage, read> blobs: array<vec4<f32>>;
// Heads (two vec2 each: wall_t, span count; wall grey, unused), then spans (one vec2 each): depth at the first row and depth change
// a row (two f16), first row | last row << 8 | grey << 16.
@group(0) @binding(3) var<storage, read> columns: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> frames: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read> grass: array<u32>;
// Arena indices grouped by condition; each dispatch shades one group.
@group(0) @binding(6) var<storage, read> order: array<u32>;
// Per pixel, frame-major: the ground it sees, built on the CPU (sim/src/render/terrain.rs):
// distance parameter (f16, low half), Lambert shade times 128 (bits 16-23); 0: no ground.
// Only the rows of a column's ground band are written (its head's `ground_rows`); rows below
// the band see the flat plane of the clearing, rows above it no ground.
@group(0) @binding(7) var<storage, read> ground_hits: array<u32>;

// The slice of `order` one dispatch shades.
struct Part {
    first: u32,
    count: u32,
    _pad0: u32,
    _pad1: u32,
};
@group(1) @binding(0) var<uniform> part: Part;

// The condition this pipeline draws: one pipeline per condition, so that the code of the
// others is compiled out. (lavapipe runs both sides of a branch under a mask: with every
// perturbation in one shader, a normal frame paid for all of them, 30% of its time.)
override CONDITION: u32 = 0u;

// Most spans one column holds (sim/src/render/columns.rs).
const COLUMN_SPANS: u32 = 16u;
const GRASS_SIZE: u32 = 256u;

// The column buffer (sim/src/render/columns.rs) holds a head per (arena, column): wall_t,
// span count, wall grey (f32 bits, u32, f32 bits, unused); then every arena's spans,
// span-major within the arena, so that the lanes of a row, shading neighbouring columns, read
// neighbouring memory.

const NORMAL: u32 = 0u;
const FOG: u32 = 1u;
const CLUTTER: u32 = 2u;
const CONTRAST: u32 = 4u;
const RDK: u32 = 5u;
const CLUTTER_BLOBS: u32 = 10u;
const NO_HIT: f32 = 1e30;

// Integer hash (lowbias32): deterministic on every adapter, unlike sin-based hashes.
fn hash(x: u32) -> u32 {
    var v = x;
    v ^= v >> 16u;
    v *= 0x7feb352du;
    v ^= v >> 15u;
    v *= 0x846ca68bu;
    v ^= v >> 16u;
    return v;
}

fn hash3(a: u32, b: u32, c: u32) -> f32 {
    return f32(hash(a ^ hash(b ^ hash(c))) >> 8u) / 16777216.0;
}

fn texel(x: i32, y: i32) -> f32 {
    let i = u32(x & i32(GRASS_SIZE - 1u)) + u32(y & i32(GRASS_SIZE - 1u)) * GRASS_SIZE;
    return f32((grass[i >> 2u] >> (8u * (i & 3u))) & 255u) / 255.0;
}

// The tileable grass texture, nearest texel (fine detail).
fn grass_nearest(p: vec2<f32>) -> f32 {
    let c = floor(p);
    return texel(i32(c.x), i32(c.y));
}

// The tileable grass texture, bilinear (smooth patches, fog puffs, contrast noise).
fn grass_smooth(p: vec2<f32>) -> f32 {
    let c = floor(p);
    let f = p - c;
    let x = i32(c.x);
    let y = i32(c.y);
    return mix(mix(texel(x, y), texel(x + 1, y), f.x), mix(texel(x, y + 1), texel(x + 1, y + 1), f.x), f.y);
}

fn lambert(n: vec3<f32>) -> f32 {
    return globals.ambient + globals.sun_intensity * max(dot(n, globals.sun), 0.0);
}

struct Hit {
    t: f32,
    grey: f32,
};

// The scene's linear distance fog at view depth t (the forward component of `dir` is 1, so
// t is the depth); the sky (t at the far plane) is not fogged.
fn distance_fog(grey: f32, t: f32) -> f32 {
    if t >= globals.far {
        return grey;
    }
    let keep = clamp((globals.distance_fog_end - t) / (globals.distance_fog_end - globals.distance_fog_start), 0.0, 1.0);
    return mix(globals.distance_fog_grey, grey, keep);
}

fn pow5(x: f32) -> f32 {
    let x2 = x * x;
    return x2 * x2 * x;
}

// The target's metal (Unity's Standard BRDF, metallic 1, gamma space, glossy reflections
// off): the reflected environment through Schlick's Fresnel, plus the sun's GGX highlight.
// `n` the unit normal, `v` the unit direction towards the eye.
fn metal(n: vec3<f32>, v: vec3<f32>) -> f32 {
    let f0 = globals.target_material.x;
    let smoothness = globals.target_material.y;
    let perceptual = 1.0 - smoothness;
    // Unity's floor on the roughness, so that a smoothness of 1 keeps a highlight.
    let r = max(perceptual * perceptual, 0.002);
    let nv = clamp(dot(n, v), 0.0, 1.0);
    let nl = clamp(dot(n, globals.sun), 0.0, 1.0);
    // Unity's safe normalisation (the sun straight behind the eye).
    let h_sum = globals.sun + v;
    let h = h_sum / sqrt(max(dot(h_sum, h_sum), 0.001));
    let nh = clamp(dot(n, h), 0.0, 1.0);
    let lh = clamp(dot(globals.sun, h), 0.0, 1.0);
    // Smith-GGX visibility times the GGX distribution times pi, in one division.
    let lambda_sum = nl * (nv * (1.0 - r) + r) + nv * (nl * (1.0 - r) + r) + 1e-5;
    let r2 = r * r;
    let d = nh * nh * (r2 - 1.0) + 1.0;
    let vdp = 0.5 * r2 / (lambda_sum * (d * d + 1e-7));
    let specular = sqrt(max(vdp, 1e-4)) * nl;
    let fresnel = f0 + (1.0 - f0) * pow5(1.0 - lh);
    let grazing = clamp(smoothness + 1.0, 0.0, 1.0);
    let reduction = 1.0 - 0.28 * r * perceptual;
    let reflected = reduction * globals.target_material.z * mix(f0, grazing, pow5(1.0 - nv));
    return globals.sun_intensity * specular * fresnel + reflected;
}

fn sky(dir: vec3<f32>) -> f32 {
    let up = dir.y / length(dir);
    return mix(0.78, 0.95, clamp(up * 3.0, 0.0, 1.0));
}

fn ground(eye: vec3<f32>, dir: vec3<f32>, t: f32, shade: f32, hidden: bool) -> f32 {
    if hidden {
        return 0.5;
    }
    let p = eye + dir * t;
    // Grass: two octaves of noise, faded to their mean with distance so far ground does not
    // alias into speckle at 155 x 86.
    // Both lookups nearest: the texture is smooth at the coarse scale, and each bilinear
    // lookup cost four loads.
    let fine = grass_nearest(p.xz * 16.0);
    let coarse = grass_nearest(p.xz * 2.0 + vec2<f32>(97.0, 31.0));
    let fade = clamp(t / 25.0, 0.0, 1.0);
    let grass = mix(fine, 0.5, fade) * 0.45 + coarse * 0.55;
    return (0.30 + 0.22 * grass) * shade;
}

fn sphere_t(eye: vec3<f32>, dir: vec3<f32>, centre: vec3<f32>, radius: f32) -> f32 {
    let oc = eye - centre;
    let a = dot(dir, dir);
    let b = dot(oc, dir);
    let c = dot(oc, oc) - radius * radius;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return NO_HIT;
    }
    let t = (-b - sqrt(disc)) / a;
    if t < globals.near {
        return NO_HIT;
    }
    return t;
}

// The nearest tree span of the column covering this row, if it is closer than `best`.
fn trees_hit(a: u32, col: u32, count: u32, row: u32, best_in: Hit) -> Hit {
    var best = best_in;
    // The heads take 2 vec2 slots each.
    let base = 2u * globals.arena_count * globals.width + a * COLUMN_SPANS * globals.width + col;
    for (var i = 0u; i < count; i++) {
        let span = columns[base + i * globals.width];
        let first = span.y & 0xffu;
        let last = (span.y >> 8u) & 0xffu;
        if row >= first && row <= last {
            let depth = unpack2x16float(span.x);
            let t = depth.x + f32(row - first) * depth.y;
            if t < best.t {
                best = Hit(t, f32(span.y >> 16u) / 255.0);
            }
        }
    }
    return best;
}

// The horizontal direction of a column's rays (unnormalised: its forward component is 1).
fn column_dir(arena: Arena, col: u32) -> vec2<f32> {
    let fwd = vec2<f32>(arena.forward_x, arena.forward_z);
    let right = vec2<f32>(-arena.forward_z, arena.forward_x);
    let ndc_x = (f32(col) + 0.5) / f32(globals.width) * 2.0 - 1.0;
    return fwd + right * (ndc_x * globals.tan_h);
}

// `wall_floor`: 0, or below every ray where the walls reach under the ground (contrast
// without terrain).
fn walls_hit(eye: vec3<f32>, dir: vec3<f32>, t: f32, grey: f32, best_in: Hit, wall_floor: f32) -> Hit {
    var best = best_in;
    let y = eye.y + t * dir.y;
    if t < best.t && y >= wall_floor && y <= globals.wall_height {
        best = Hit(t, grey);
    }
    return best;
}

// Floating blobs between the trial's start and its target, placed on the CPU
// (`clutter_blobs` in sim/src/render/mod.rs): centre, radius (0: not drawn).
fn clutter_hit(eye: vec3<f32>, dir: vec3<f32>, a: u32, best_in: Hit) -> Hit {
    var best = best_in;
    for (var i = 0u; i < CLUTTER_BLOBS; i++) {
        let blob = blobs[a * CLUTTER_BLOBS + i];
        if blob.w <= 0.0 {
            continue;
        }
        let t = sphere_t(eye, dir, blob.xyz, blob.w);
        if t < best.t {
            let n = normalize(eye + dir * t - blob.xyz);
            best = Hit(t, (0.15 + 0.05 * f32(i)) * lambert(n));
        }
    }
    return best;
}

// Drifting fog in its box: the light the ray's path through the box scatters towards white.
fn fog(eye: vec3<f32>, dir: vec3<f32>, t_end: f32, grey: f32, seconds: f32) -> f32 {
    let lo = globals.fog_centre - globals.fog_half;
    let hi = globals.fog_centre + globals.fog_half;
    let inv = 1.0 / dir;
    let ta = (lo - eye) * inv;
    let tb = (hi - eye) * inv;
    let t_near = max(max(min(ta.x, tb.x), min(ta.y, tb.y)), max(min(ta.z, tb.z), 0.0));
    let t_far = min(min(max(ta.x, tb.x), max(ta.y, tb.y)), min(max(ta.z, tb.z), t_end));
    if t_far <= t_near {
        return grey;
    }
    let mid = eye + dir * (0.5 * (t_near + t_far));
    // Puffs (2-3 units across by default), drifting along +z.
    let puff = grass_smooth(mid.xz * globals.fog_puff_frequency + vec2<f32>(0.0, seconds * globals.fog_drift));
    let path = (t_far - t_near) * length(dir);
    let amount = 1.0 - exp(-globals.fog_density * globals.fog_strength * path * (0.5 + puff));
    return mix(grey, globals.fog_grey, amount);
}

fn pixel(a: u32, within: u32) -> f32 {
    // within / width through a float reciprocal (integer division has no vector form on the
    // CPU); exact for frames under 2^22 pixels, corrected for the rounding at row ends.
    var row = u32((f32(within) + 0.5) / f32(globals.width));
    if row * globals.width > within {
        row -= 1u;
    }
    let col = within - row * globals.width;
    let arena = arenas[a];
    let condition = CONDITION;
    let seconds = f32(arena.decisions) * globals.seconds_per_decision;

    let eye = arena.eye;
    let d2 = column_dir(arena, col);
    let ndc_y = 1.0 - (f32(row) + 0.5) / f32(globals.height) * 2.0;
    let dir = vec3<f32>(d2.x, ndc_y * globals.tan_v, d2.y);
    let head = columns[2u * (a * globals.width + col)];
    let head2 = columns[2u * (a * globals.width + col) + 1u];
    let wall_grey = bitcast<f32>(head2.x);

    var hit = Hit(globals.far, sky(dir));
    let hidden_terrain = condition == CONTRAST;
    // Contrast without a ground plane (the build disables its terrain): sky, and walls that
    // reach below the horizon.
    let groundless = hidden_terrain && globals.contrast_keeps_ground == 0.0;
    if !groundless {
        if row >= (head2.y >> 8u) {
            let t = -eye.y / dir.y;
            hit = Hit(t, ground(eye, dir, t, globals.ambient + globals.sun_intensity * max(globals.sun.y, 0.0), hidden_terrain));
        } else if row >= (head2.y & 0xffu) {
            let ground_word = ground_hits[a * globals.width * globals.height + within];
            if ground_word != 0u {
                let t = unpack2x16float(ground_word).x;
                hit = Hit(t, ground(eye, dir, t, f32(ground_word >> 16u) / 128.0, hidden_terrain));
            }
        }
    }
    hit = walls_hit(eye, dir, bitcast<f32>(head.x), wall_grey, hit, select(0.0, -3.0e38, groundless));
    if !hidden_terrain {
        hit = trees_hit(a, col, head.y, row, hit);
    }
    let tt = sphere_t(eye, dir, arena.target_centre, arena.target_radius);
    if tt < hit.t {
        let n = normalize(eye + dir * tt - arena.target_centre);
        hit = Hit(tt, metal(n, -normalize(dir)));
    }
    if condition == CLUTTER {
        hit = clutter_hit(eye, dir, a, hit);
    }

    var grey = distance_fog(hit.grey, hit.t);
    if condition == FOG {
        grey = fog(eye, dir, hit.t, grey, seconds);
    } else if condition == CONTRAST {
        // out = (mod - 0.5) * image + 0.5, mod the noise mapped onto [mod at 0, mod at 1], one
        // texel a cell, at an offset redrawn contrast_clock.x times a second.
        let tick = u32(seconds * globals.contrast_frames_per_second);
        let shift = hash(arena.seed ^ (tick * 0x9e3779b9u));
        let n = grass_smooth(vec2<f32>(f32(col) / globals.contrast_cell.x, f32(row) / globals.contrast_cell.y) + vec2<f32>(f32(shift & 255u), f32((shift >> 8u) & 255u)));
        let m = globals.contrast_mod.x + (globals.contrast_mod.y - globals.contrast_mod.x) * n;
        grey = mix(grey, (m - 0.5) * grey + 0.5, globals.contrast_strength);
    } else if condition == RDK {
        // Dots on a 3 px lattice; a moves_together share drifts right one cell a decision, the rest
        // jump at random every decision.
        let decision = arena.decisions;
        let cell_x = col / 3u;
        let cell_y = row / 3u;
        let moves_together = hash3(cell_x, cell_y, arena.seed ^ 0x51u) < globals.rdk_coherence;
        var key = hash(cell_y * 1031u + ((cell_x + 1024u - (decision % 1024u)) % 1024u) * 7u + arena.seed);
        if !moves_together {
            key = hash(cell_y * 1031u + cell_x * 7u + decision * 92821u + arena.seed);
        }
        let dot_here = f32(key >> 8u) / 16777216.0 < globals.rdk_density * globals.rdk_strength;
        if dot_here {
            grey = select(0.0, 1.0, (key & 1u) == 1u);
        }
    }
    return clamp(grey, 0.0, 1.0);
}

// One invocation per output word of one arena's frame: the 4 bytes of the word that belong
// to this frame. Frames are 13,330 bytes, so the first and last word of a frame may be shared
// with its neighbour: those are OR-ed in atomically (the buffer is cleared before the pass),
// the rest are stored. The arena is the workgroup row's, so its data is uniform.
@compute @workgroup_size(64)
fn render(@builtin(global_invocation_id) id: vec3<u32>, @builtin(workgroup_id) group: vec3<u32>) {
    let frame_bytes = globals.width * globals.height;
    let a = order[part.first + group.y];
    let frame_start = a * frame_bytes;
    let frame_end = frame_start + frame_bytes;
    let word = frame_start / 4u + id.x;
    if word * 4u >= frame_end {
        return;
    }
    var packed = 0u;
    var whole = true;
    for (var k = 0u; k < 4u; k++) {
        let g = word * 4u + k;
        if g >= frame_start && g < frame_end {
            packed |= u32(pixel(a, g - frame_start) * 255.0 + 0.5) << (8u * k);
        } else {
            whole = false;
        }
    }
    if whole {
        atomicStore(&frames[word], packed);
    } else {
        atomicOr(&frames[word], packed);
    }
}

// The floor cost: the same dispatch and readback, one constant byte per pixel.
@compute @workgroup_size(64)
fn render_empty(@builtin(global_invocation_id) id: vec3<u32>) {
    let word = id.x + id.y * globals.groups_per_row * 64u;
    if word * 4u >= globals.total_bytes {
        return;
    }
    atomicStore(&frames[word], 0x80808080u);
}
