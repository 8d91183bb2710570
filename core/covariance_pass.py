"""Covariance pass (paper section 5, Fig. 1 step 1): K light paths per pixel, light -> surface -> lens.

Each path starts at a random pixel, lens and shutter position (stratified per pixel), finds the
first surface, samples a light there, and carries a 5x5 spectrum covariance from the light to the
sensor: light initialisation (rect, disk, point, spot, sun; a textured world by the angular spectrum
of its map around the sampled direction, a plain-colour world has none),
the light's motion frame, travel with the occlusion grid's blocker added where the segment meets
occluders (in the occluders' moving frame: the grid's mean velocity of the voxels met), reflection
(foreshortening, curvature from the shading normals, texture spectrum, cosine, BRDF lobe, the
receiver's motion frame with translation and spin), travel to the lens with its occluders, the
camera's motion frame and the thin lens. Per pixel the covariances are averaged with
the radiance weights of eq. 21 (luminance of the unshadowed light sample; pixels whose paths carry
no radiance, e.g. mirrors lit only through reflection, fall back to the plain mean).

Confluence (issue 5, item 6): per path we also record whether it met an occluder, the circle of
confusion and the projected motion over the shutter, both in pixels.

Work that cannot change the field is left out (the field stays bit-identical): paths without
weight in tiles that have some get no chain (they cannot enter the eq. 21 average; both segments
are still marched for the occluded pass), and the chain runs on the (x, y, theta, phi) block
alone except for paths on moving surfaces, behind moving occluders (or with moving lights or
camera), as no operator but the motion frames feeds the time row and column. Where more than
MOVING_SPLIT of a chunk's rows need the time row, the still rows run the 4 x 4 chain alone
instead of with the whole set (helicopter, one thread: 160x90 0.237 -> 0.213 s, 320x180 0.867
-> 0.837 s; a third of its rows are behind the rotor or on it; snooker, a tenth, unchanged).

Moving occluders (fifth session): equal-spp relMSE ratio adaptive/uniform (bench/bench_quality.py,
4096-spp references, 160x90), without -> with their moving frame: 32 spp, seeds 1-6, snooker 0.224
-> 0.219, helicopter 0.385 -> 0.392, test scene 0.538 -> 0.549; 64 spp, seeds 1-6, snooker 0.241
-> 0.244, helicopter 0.433 -> 0.439 (the helicopter's body under the rotor 0.282 -> 0.226 of
uniform's error, the rotor 0.310 -> 0.324): no change beyond the seeds' spread. The pass costs about
7% more on the helicopter (more paths on the 5 x 5 chain).

Cost (issue: cheaper covariance pass, all changes bit-identical): at 160x90, K = 16 per 2x2 tile,
one thread, the pass runs 1.50e9 (helicopter) and 1.05e9 (snooker) instructions (callgrind), 9%
and 4.5% fewer than before (1.65e9, 1.10e9); times best of 20 on a loaded machine: helicopter 0.207 -> 0.196 s,
snooker 0.159 -> 0.150 s (320x180: 0.867 -> 0.796, 0.583 -> 0.571). Split at 320x180
(helicopter): marches ~25%, chain ~30% (~800 ns per path: ~1600 array operations on 16384 rows,
each at NumPy's per-element rate), ray casting, surfaces, shading and light samples ~25%, the
rest glue and the block sums. All textures' tiles are one table; the chain's block is written
through a slice when every row was traced; blockers are added row by row; one still light's
frame is broadcast; the skipped paths' complement gathers only the fields the chain reads.
Dropped: the chain on the ten upper entries of the symmetric 4x4 block (13% fewer chain
instructions, but S moves by up to 2.5e-12 of its largest entry in one snooker tile), np.hypot
as sqrt (7x cheaper, not bit-identical), full-length blocker rows (not faster at 30% occluded).
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from . import covariance as cv
from . import covariance_chain as ch
from . import curvature, geometry, lights, materials
from .geometry import MOTION_H
from .sampling import stratified_samples
from .workers import in_order
from .scene import LIGHT_DISK, LIGHT_POINT, LIGHT_RECT, LIGHT_SPOT, LIGHT_SUN

LUMA = np.array([0.2126, 0.7152, 0.0722])
PATHS_PER_CHUNK = 32768          # covariance paths traced at once (cancel / progress granularity;
#                                  16384 until the sixth session: the helicopter's 320x180 pass at
#                                  tile 4, two workers, best of 5, 0.219-0.248 -> 0.167-0.190 s,
#                                  fewer NumPy calls per path; peak RSS of a render 233 -> 247 MB;
#                                  other random streams: equal-spp seeds 1-6 snooker 0.166 -> 0.165,
#                                  helicopter 0.254 -> 0.259, within the seeds' spread)
GLOSSY_SHARE_MIN = 0.1           # specular share of the albedo above which the GGX lobe band-limits
TEXTURE_TILES = 4                # tiles per texture side whose spectrum covariance is tabulated
ENV_TILES = 16                   # tiles per side of the world map's angular spectrum table
TEXTURE_TILE_MIN = 8             # texels: smallest tile side (windows must span a pattern's period)
OCCLUSION_MIN = 0.25             # projected normal moment (voxels) for a path to count as occluded
EDGE_MIN_REL = 1e-3              # blocker edge width floor, relative to the voxel size
POINT_RADIUS_REL = 1e-4          # point-light size floor relative to the scene size
MOVING_SPLIT = 0.25              # share of 5 x 5 rows above which the still rows skip the full set's 4 x 4 chain
SKIP_KEEP_MAX = 0.8              # paths(group=): trace every hit when more than this share is needed


@dataclass
class CovarianceField:
    """Per-pixel result of the pass over P pixels (flat y * W + x of the listed pixels).

    S (Q, 5, 5) float64 eq. 21 averages over (px, py, u, v, t) (cycles per pixel, per aperture
    radius, per shutter unit): one per pixel (Q = P) or, with ``block``, one per tile (``pixel_S``
    gives every pixel's); weight (P,) summed path luminance; occluded (P,) fraction of paths that met an
    occluder; defocus (P,) mean circle-of-confusion radius (px); motion (P,) mean projected motion over
    the shutter (px); mirror (P,) fraction of paths that hit a perfect mirror (whose single-bounce
    prediction misses what the mirror reflects); textured (P,) fraction of paths that hit a
    material with a diffuse texture; silhouette (P,) bool: the pixel's paths hit more
    than one object (a miss counts as one); paths (int) traced;
    done (P,) bool pixels whose paths were all traced; block (P,) int64 or None: with tiles, the
    tile each pixel took its field from, its row of S (0 .. Q - 1; pixels of one tile share every
    field)."""

    S: np.ndarray
    weight: np.ndarray
    occluded: np.ndarray
    defocus: np.ndarray
    motion: np.ndarray
    mirror: np.ndarray
    textured: np.ndarray
    silhouette: np.ndarray
    paths: int
    done: np.ndarray
    block: np.ndarray | None = None

    def pixel_S(self) -> np.ndarray:
        """(P, 5, 5) every listed pixel's S (with tiles, a copy of its tile's)."""
        return self.S if self.block is None else np.take(self.S, self.block, axis=0)


@dataclass
class _ChunkSums:
    """Per-block sums over the K paths of one chunk of n blocks: acc_w, acc_1 (n, 25) weighted and
    plain covariance sums; tot_w, tot_1 (n,) their weights; occ, coc, mot, mir, tex (n,) as in
    CovarianceField before the mean; omin, omax (n,) smallest and largest object hit."""

    acc_w: np.ndarray
    acc_1: np.ndarray
    tot_w: np.ndarray
    tot_1: np.ndarray
    occ: np.ndarray
    coc: np.ndarray
    mot: np.ndarray
    mir: np.ndarray
    tex: np.ndarray
    omin: np.ndarray
    omax: np.ndarray


class CovarianceTracer:
    """Tables built once per render for covariance paths: shape operators, texture tiles, the
    occlusion grid, light sizes. ctx: uniform.TraceContext; grid: occlusion_grid.OcclusionGrid."""

    def __init__(self, ctx, grid):
        self.ctx = ctx
        self.scene = scene = ctx.scene
        self.grid = grid
        self.K_obj = curvature.shape_operators(scene) if scene.n_triangles else np.zeros((0, 3, 3))
        # world shape operators of the triangles of still objects, once (moving ones per path)
        obj = np.asarray(scene.tri_object, np.int64)
        self.tri_still = (np.ones(obj.size, bool) if ctx.motion is None else ctx.motion.static[obj])
        self.K_world = np.zeros_like(self.K_obj)
        s = np.flatnonzero(self.tri_still & np.any(self.K_obj != 0, axis=(1, 2)))
        if s.size:
            lin = np.eye(3)[None].repeat(s.size, 0) if ctx.motion is None else ctx.motion.lin0[obj[s]]
            self.K_world[s] = curvature.to_world(self.K_obj[s], lin)
        self.K_world3 = np.ascontiguousarray(np.moveaxis(self.K_world, 0, -1))     # (3, 3, T)
        # every texture's tile table as rows (c00, c01, c10, c11) of one array, tile (j, i) of
        # texture x at row tex_off[x] + j * tex_tw[x] + i; a last 1x1 zero table for tex = -1
        tiles = [_texture_tiles(scene.texture(i)) for i in range(scene.tex_shape.shape[0])] + [np.zeros((1, 1, 2, 2))]
        self.tex_th = np.array([a.shape[0] for a in tiles], np.int64)
        self.tex_tw = np.array([a.shape[1] for a in tiles], np.int64)
        self.tex_off = np.cumsum(self.tex_th * self.tex_tw) - self.tex_th * self.tex_tw
        self.tex_table = np.concatenate([a.reshape(-1, 4) for a in tiles])
        # surface uv derivatives of textured triangles that do not move, once (moving ones per path)
        n_tri = int(scene.n_triangles)
        self.uv_still = np.zeros(n_tri, bool)
        jp0, jp1 = np.zeros((n_tri, 3)), np.zeros((n_tri, 3))   # rows of the uv map's J^+
        if n_tri and scene.tex_shape.shape[0]:
            tex = np.flatnonzero(scene.mat_diffuse_tex[scene.tri_material] >= 0)
            moves = np.any(scene.positions != scene.positions[:1], axis=(0, 2))           # (V,)
            tex = tex[self.tri_still[tex] & ~moves[scene.tri_vertices[tex]].any(axis=1)]
            self.uv_still[tex] = True
            jp0[tex], jp1[tex] = ch.texture_rows(*self._uv_derivatives(tex, np.zeros(tex.size)))
        self.jp6 = np.ascontiguousarray(np.concatenate([jp0, jp1], axis=1).T)   # (6, T) component-first
        world = int(scene.world_tex)
        self.env_tiles = (_texture_tiles(scene.texture(world), ENV_TILES)
                          if world >= 0 and ctx.lights.world_lit else None)
        size = grid.cell * float(max(grid.shape.max(), 1))
        self.scene_size = size if np.isfinite(size) and size > 0 else 1.0
        self.dims = scene.active_dims()
        self.has_motion = scene.has_motion          # (a scan of every key: once)
        # area-light frames at key 0 (still lights keep them): spectrum entries, unit axes (3, L)
        lt = ctx.lights
        self.area0 = None
        if lt.n and np.any((lt.type == LIGHT_RECT) | (lt.type == LIGHT_DISK)):
            self.area0 = self._area_frames(np.arange(lt.n), np.zeros(lt.n))

    # ---- the pass ---------------------------------------------------------------------------
    def trace(self, pixels, k: int, rng, progress=None, cancel=None, tile: int = 1,
              workers: int = 1) -> CovarianceField:
        """K paths for each listed flat pixel index (P,), in chunks; ``progress(fraction)`` after
        each chunk, ``cancel()`` before each is started (then the rest stays undone). tile > 1: K
        paths per tile x tile block of image pixels instead (stratified over the whole block,
        clipped to the image), every listed pixel getting its block's field; the covariances stay
        in per-pixel units. workers: chunks traced at once on threads; each chunk draws from its
        own generator seeded from ``rng`` up front, so the field does not depend on ``workers``."""
        pixels = np.asarray(pixels, np.int64)
        tile = max(int(tile), 1)
        if tile == 1:
            return self._trace_blocks(pixels, k, rng, progress, cancel, 1, workers)
        w = self.ctx.camera.width
        ntx = -(-w // tile)
        block = (pixels // w // tile) * ntx + (pixels % w) // tile
        blocks, inv = np.unique(block, return_inverse=True)
        f = self._trace_blocks(blocks, k, rng, progress, cancel, tile, workers)
        # (S stays per tile: 200 bytes a pixel expanded, 1.7 GB at 3840x2160)
        return CovarianceField(S=f.S, weight=f.weight[inv], occluded=f.occluded[inv],
                               defocus=f.defocus[inv], motion=f.motion[inv], mirror=f.mirror[inv],
                               textured=f.textured[inv], silhouette=f.silhouette[inv], paths=f.paths,
                               done=f.done[inv], block=inv.astype(np.int64, copy=False))

    def _trace_blocks(self, pixels, k, rng, progress, cancel, tile, workers) -> CovarianceField:
        """The pass over flat indices (P,) of tile x tile blocks of the image (tile = 1: pixels),
        blocks numbered row-major over ceil(W / tile) columns."""
        p = pixels.size
        k = max(int(k), 1)
        per_chunk = max(1, PATHS_PER_CHUNK // k)
        acc_w = np.zeros((p, 25))
        acc_1 = np.zeros((p, 25))
        tot_w = np.zeros(p)
        tot_1 = np.zeros(p)
        occ = np.zeros(p)
        coc = np.zeros(p)
        mot = np.zeros(p)
        mir = np.zeros(p)
        tex = np.zeros(p)
        omin = np.full(p, np.iinfo(np.int64).max)
        omax = np.full(p, np.iinfo(np.int64).min)
        done = np.zeros(p, bool)
        paths = 0
        per_chunk = max(1, -(-p // max(-(-p // per_chunk), 1)))   # equal chunks: threads finish together
        n_chunks = -(-p // per_chunk)
        seeds = rng.integers(0, 2 ** 63, n_chunks)
        chunk_rows = (np.arange(c * per_chunk, min(p, (c + 1) * per_chunk)) for c in range(n_chunks))
        jobs = ((rows, (lambda rows=rows, seed=seed: self._chunk(pixels[rows], k, tile, seed)))
                for rows, seed in zip(chunk_rows, seeds))
        consumed = 0
        for rows, s in in_order(jobs, workers, cancel, "covblur-covariance"):
            acc_w[rows] += s.acc_w
            acc_1[rows] += s.acc_1
            tot_w[rows] += s.tot_w
            tot_1[rows] += s.tot_1
            occ[rows] += s.occ
            coc[rows] += s.coc
            mot[rows] += s.mot
            mir[rows] += s.mir
            tex[rows] += s.tex
            omin[rows] = np.minimum(omin[rows], s.omin)
            omax[rows] = np.maximum(omax[rows], s.omax)
            done[rows] = True
            paths += rows.size * k
            consumed += 1
            if progress is not None:
                progress(consumed / n_chunks)
        weighted = tot_w > 0
        S = np.where(weighted[:, None], acc_w / np.where(weighted, tot_w, 1.0)[:, None],
                     acc_1 / np.maximum(tot_1, 1.0)[:, None])
        S = S.reshape(p, 5, 5)
        S = 0.5 * (S + np.swapaxes(S, 1, 2))
        n = np.maximum(np.where(done, float(k), 1.0), 1.0)
        return CovarianceField(S=S, weight=tot_w, occluded=occ / n, defocus=coc / n, motion=mot / n,
                               mirror=mir / n, textured=tex / n, silhouette=done & (omax > omin), paths=paths,
                               done=done)

    def _chunk(self, blocks, k, tile, seed) -> "_ChunkSums":
        """K paths for each of the flat block indices ``blocks`` (n,), drawn from a generator
        seeded by ``seed``; their per-block sums. Runs in a worker thread: reads the tables only."""
        cam = self.ctx.camera
        W, H = cam.width, cam.height
        rng = np.random.default_rng(int(seed))
        smp = stratified_samples(np.full(blocks.size, k), blocks, -(-W // tile), rng, self.dims,
                                 self.scene.shutter_curve, shading=False)   # paths draw their own
        spx = smp.px
        if tile > 1:           # block coordinates -> image pixels, the edge blocks clipped
            b = np.floor(spx)
            lo = b * tile
            ext = np.minimum(lo + tile, np.array([W, H], np.float64)) - lo
            spx = lo + (spx - b) * ext
        X, e, o, d, m, r, tx, ob = self.paths(spx, smp.lens, smp.time, rng, k)
        flat = X.reshape(25, -1)   # paths come grouped by block, k each: sum by reshaping
        ok = np.isfinite(flat).all(axis=0)
        e = np.where(ok & np.isfinite(e), np.maximum(e, 0.0), 0.0)
        if not ok.all():
            flat = np.where(ok, flat, 0.0)
        ob = ob.reshape(-1, k)
        return _ChunkSums(acc_w=_block_sums(flat * e, k), acc_1=_block_sums(flat, k),
                          tot_w=e.reshape(-1, k).sum(1), tot_1=ok.reshape(-1, k).sum(1),
                          occ=o.reshape(-1, k).sum(1), coc=d.reshape(-1, k).sum(1), mot=m.reshape(-1, k).sum(1),
                          mir=r.reshape(-1, k).sum(1), tex=tx.reshape(-1, k).sum(1),
                          omin=ob.min(1), omax=ob.max(1))

    def paths(self, px, lens, time, rng, group: int = 0):
        """Covariances of N camera samples: px (N, 2), lens (N, 2), time (N,). Returns (X (5, 5, N)
        over (px, py, u, v, t) in core.covariance's matrix-first layout, weight (N,) luminance,
        occluded (N,) 0/1, coc (N,) px, motion (N,) px, mirror (N,) 0/1, textured (N,) 0/1 (a
        material with a diffuse texture), object hit (N,) int, -1 on misses). Misses carry a zero
        covariance weighted by the world's luminance.
        group > 0: the rows come in consecutive groups of ``group`` paths that only enter eq. 21
        averages (weighted by ``weight``, or plain where no row of a group with a finite
        covariance has weight): rows without weight in groups that have some get X = 0 instead
        of being traced (they cannot change those averages)."""
        ctx, scene, cam = self.ctx, self.scene, self.ctx.camera
        n = px.shape[0]
        time = np.broadcast_to(np.asarray(time, np.float64), (n,))
        org, d = cam.rays(px, lens, time)
        hits = ctx.accel.intersect(org, d, time, cam.clip_tmax(px))
        surf = geometry.surface(scene, hits, time, d, ctx.motion)
        X = np.zeros((5, 5, n))
        weight = np.zeros(n)
        occluded = np.zeros(n)
        coc = np.zeros(n)
        motion = np.zeros(n)
        mirror = np.zeros(n)
        textured = np.zeros(n)
        miss = ~surf.valid
        if ctx.lights.world_lit and np.any(miss):
            weight[miss] = _luma(ctx.lights.world_radiance(d[miss]))
        h = np.flatnonzero(surf.valid)
        if h.size == 0:
            return X, weight, occluded, coc, motion, mirror, textured, surf.obj.astype(np.int64)
        t = time[h]
        rows = surf.rows(h)
        wo = -d[h]
        sh = materials.prepare(scene, rows, wo)
        ls = lights.sample(ctx.lights, rows.p, t, rng.random((h.size, 2)), rng.random(h.size))
        f, _ = materials.eval_shading(sh, ls.wi)
        inv_pdf = np.where(ls.pdf > 0, 1.0 / np.where(ls.pdf > 0, ls.pdf, 1.0), 0.0)
        e = _luma(f * ls.radiance * inv_pdf[:, None])
        if ctx.has_emission:
            e = e + _luma(materials.emission(scene, rows.material))
        weight[h] = np.where(np.isfinite(e), e, 0.0)

        # from here on component-first: covariances (5, 5, n), vectors (3, n) (contiguous rows)
        # occlusion along both segments for every hit (the occluded pass counts every path)
        p3, ng3 = _vec(rows.p), _vec(rows.ng)
        seg_a, seg_len = self._light_segment(ls, p3)
        moves = self.grid.velocity is not None        # moving occluders: their velocities too
        N1, s1, *V1 = self.grid.march_components(seg_a, p3, n_b=ng3, velocity=moves)
        lens_pt = _vec(self._lens_points(lens[h], t))
        N2, s2, *V2 = self.grid.march_components(p3, lens_pt, n_a=ng3, velocity=moves)
        u_wo = ch._unit(_vec(wo))
        o1 = _occluded(N1, ch._unit(-_vec(ls.wi)))
        o2 = _occluded(N2, u_wo)
        # a blocker only where the segment counts as occluded (the chain adds no other)
        V1, V2 = (np.where(o, v[0], 0.0) if v else None for o, v in ((o1, V1), (o2, V2)))
        depth = self._depth(rows.p, p3, t)
        px_size = np.maximum(depth, 0.0) / cam.pixels_per_tan       # m per pixel at the receiver
        dl = lens_pt - p3
        dist = np.sqrt(dl[0] * dl[0] + dl[1] * dl[1] + dl[2] * dl[2])
        seg = (seg_len, N1, s1, o1, dist, N2, s2, o2, px_size, u_wo, V1, V2)

        pos = np.isfinite(weight) & (weight > 0)
        if group > 0:                       # hits whose covariance can enter the group's average
            need = pos[h] | ~np.repeat(pos.reshape(-1, group).any(axis=1), group)[h]
            q = np.flatnonzero(need)
            if q.size > SKIP_KEEP_MAX * h.size:     # too few to skip: the row gathers cost more
                need, q = None, np.arange(h.size)
        else:
            need, q = None, np.arange(h.size)
        # the time row and column only for paths some motion reaches (core.covariance: the
        # (x, y, theta, phi) block evolves the same without them)
        lt = ctx.lights
        dim = 5 if cam.moving or (lt.motion is not None and not np.all(lt.motion.static)) else 4
        self._trace_into(X, h, q, rows, t, sh, ls, seg, dim)
        if q.size < h.size:
            # groups whose weighted rows all came out non-finite fall back to the plain mean:
            # there the skipped rows count too
            counted = pos & miss
            counted[h[q]] = pos[h[q]] & np.isfinite(X.reshape(25, n)[:, h[q]]).all(axis=0)
            extra = np.flatnonzero(~need & ~np.repeat(counted.reshape(-1, group).any(axis=1), group)[h])
            if extra.size:
                self._trace_into(X, h, extra, rows, t, sh, ls, seg, dim)
        occluded[h] = (o1 | o2).astype(np.float64)
        coc[h] = self._coc(depth)
        motion[h] = self._screen_motion(rows.p, surf.velocity[h], t)
        mirror[h] = (sh.mirror & (_luma(sh.ks) > GLOSSY_SHARE_MIN * _luma(sh.kd + sh.ks))).astype(np.float64)
        textured[h] = scene.mat_diffuse_tex[rows.material] >= 0
        return X, weight, occluded, coc, motion, mirror, textured, surf.obj.astype(np.int64)

    def _trace_into(self, X, h, q, rows, t, sh, ls, seg, dim):
        """X[..., h[q]] = the chain of the hits q (k,) (indices into the hit rows: their surface
        ``rows``, times t, shading sh, light samples ls, the marched segments ``seg`` of paths()).
        dim 4: without the time row and column, then the hits on moving surfaces, or behind
        moving occluders, in full."""
        inp = self._chain_inputs(q, rows, t, sh, ls, seg)
        mv = ch._rows_nonzero(inp["v"], inp["w"], inp["V1"], inp["V2"]) if dim == 4 else None
        if mv is not None and mv.size > MOVING_SPLIT * q.size:   # the still rows alone in 4 x 4
            still = np.setdiff1d(np.arange(q.size), mv, assume_unique=True)
            if still.size:
                X[:4, :4, h[q[still]]] = self._chain(_sub_inputs(inp, still), 4)
        else:
            idx = h[q]
            if idx.size == X.shape[-1]:     # every row (h, q sorted and unique): a slice, no scatter
                idx = slice(None)
            X[:dim, :dim, idx] = self._chain(inp, dim)
        if mv is not None:
            X[:, :, h[q[mv]]] = self._chain(_sub_inputs(inp, mv), 5)

    def _chain_inputs(self, q, rows, t, sh, ls, seg):
        """The chain's per-path inputs for the hits q (k,) (see _trace_into): a dict of arrays
        with k rows (component-first ones along their last axis; ``ls`` a LightSample, ``p``
        (k, 3)); K, T, v, w, V1, V2 None when no row has them (V1, V2 (3, k): the occluders'
        velocities on the two segments)."""
        seg_len, N1, s1, o1, dist, N2, s2, o2, px_size, u_wo, V1, V2 = seg
        if q.size < t.size:
            rows, sh, ls = (_take_fields(rows, q, _CHAIN_ROWS), _take_fields(sh, q, _CHAIN_SHADING),
                            _take_fields(ls, q, _CHAIN_LIGHT))
            t = t[q]
            seg_len, s1, o1, dist, s2, o2, px_size = (a[q] for a in (seg_len, s1, o1, dist, s2, o2, px_size))
            N1, N2, u_wo = (np.take(a, q, axis=1) for a in (N1, N2, u_wo))
            V1, V2 = (None if v is None else np.take(v, q, axis=1) for v in (V1, V2))
        return dict(ls=ls, p=rows.p, t=t, seg_len=seg_len, N1=N1, s1=s1, o1=o1, dist=dist, N2=N2,
                    s2=s2, o2=o2, px_size=px_size, u_wo=u_wo, V1=_any(V1), V2=_any(V2), ns=_vec(rows.ns),
                    B=self._lobes(sh), K=self._shape(rows, t),
                    T=self._texture(rows, t), v=_opt_vec(self._velocity(rows)),
                    w=_opt_vec(self._spin(rows, t)))

    def _chain(self, inp, dim):
        """The light -> surface -> lens chain of the paths ``inp`` (_chain_inputs): X (dim, dim, k)
        over (px, py, u, v, t); dim 4 leaves out the time row and column."""
        cam = self.ctx.camera
        t, ls = inp["t"], inp["ls"]
        Xh, ex, ey = self._light(ls, t.size, t, dim)
        Xh = self._light_motion(Xh, ex, ey, ls, inp["p"], t)
        self._travel_occluded(Xh, ex, ey, inp["N1"], inp["s1"], inp["o1"], inp["seg_len"], inp["px_size"],
                              inp["V1"])
        Xh, ex, ey = ch._reflect(Xh, ex, ey, inp["ns"], inp["u_wo"], inp["B"], inp["K"], None,
                                 inp["v"], inp["w"], Tf=inp["T"])
        self._travel_occluded(Xh, ex, ey, inp["N2"], inp["s2"], inp["o2"], inp["dist"],
                              inp["px_size"] * (1.0 - inp["s2"]), inp["V2"])
        self._camera_motion(Xh, ex, ey, t)
        A, _ = cam.to_world(t if cam.moving else t[:1])
        return ch._camera_lens(Xh, ex, ey, A if cam.moving else A[0],     # a still camera: one rotation
                               cam.focus_distance, cam.aperture_radius,
                               np.array([cam.pixels_per_tan, cam.pixels_per_tan * cam.pixel_aspect]))

    # ---- pieces of a path -------------------------------------------------------------------
    def _light_segment(self, ls, p):
        """Light end of the first segment for shading points p (3, n) and its length (n,): the
        sampled light point, or 2 scene sizes away along wi for sun and world samples."""
        wi = _vec(ls.wi)
        far = 2.0 * self.scene_size
        length = np.where(np.isfinite(ls.dist) & (ls.dist > 0), ls.dist, far)
        start = p + wi * length
        st = start - p
        return start, np.sqrt(st[0] * st[0] + st[1] * st[1] + st[2] * st[2])

    def _light(self, ls, n, t, dim=5):
        """Light covariance in the leaving ray's frame for n light samples ls at times t:
        (X (dim, dim, n), ex, ey (3, n)) (dim 4: without the time row and column)."""
        lt = self.ctx.lights
        d = -_vec(ls.wi)                             # light -> surface
        idx = ls.light
        r = np.flatnonzero(idx >= 0)
        li = idx[r]
        kind = lt.type[li]
        area = (kind == LIGHT_RECT) | (kind == LIGHT_DISK)
        every = r.size == n and area.all()          # the common case: no row gathers
        if not every:                               # rows no light sets: no spectrum, any frame
            X = np.zeros((dim, dim, n))
            ex, ey = ch._any_frame(d)
            world = idx == lights.WORLD
            if self.env_tiles is not None and np.any(world):
                q = np.flatnonzero(world)
                X[2:4, 2:4][..., q] = np.moveaxis(_environment(self.env_tiles, ls.wi[q], ex[:, q].T, ey[:, q].T), 0, -1)
        if r.size == 0:
            return X, ex, ey
        size = lt.size[li]
        if np.any(area):
            q = slice(None) if every else area
            la = li[q]
            if la.size and np.all(la == la[0]) and lt.motion.static[la[0]]:   # one still light: broadcast
                a, b, tx, ty, nz = (v[..., la[0]:la[0] + 1] for v in self.area0)
                a, b = np.broadcast_to(a, la.shape), np.broadcast_to(b, la.shape)
            elif lt.motion.static[la].all():        # still lights: their key-0 frames
                a, b, tx, ty, nz = (np.take(v, la, axis=-1) for v in self.area0)
            else:
                a, b, tx, ty, nz = self._area_frames(la, t[r[q]])
            out = ch._area_leave(a, b, tx, ty, nz, ch._unit(d if every else d[:, r[area]]), dim, right_handed=True)
            if every:
                X, ex, ey = out
            else:
                a = r[area]
                X[..., a], ex[:, a], ey[:, a] = out
        point = (kind == LIGHT_POINT) | (kind == LIGHT_SPOT)
        if np.any(point):
            q = r[point]
            floor = POINT_RADIUS_REL * self.scene_size
            spot = kind[point] == LIGHT_SPOT
            Sp = np.where(spot[:, None, None],
                          cv.light_spot(size[point, 0], lt.spot[li[point], 0], lt.spot[li[point], 1], floor),
                          cv.light_point(size[point, 0], floor))
            X[..., q] = np.moveaxis(Sp[:, :dim, :dim], 0, -1)
            ex[:, q], ey[:, q] = ch._any_frame(ch._unit(d[:, q]))
        sun = kind == LIGHT_SUN
        if np.any(sun):
            q = r[sun]
            X[..., q] = np.moveaxis(cv.light_sun(size[sun, 0])[:, :dim, :dim], 0, -1)     # angular only
            ex[:, q], ey[:, q] = ch._any_frame(ch._unit(d[:, q]))
        return X, ex, ey

    def _area_frames(self, li, t):
        """Rect and disk lights li (m,) at times t (m,): their spectrum entries (a, b) (m,)
        (cv._area_light of the world sizes) and unit emission frame tx, ty, n (3, m), ty negated
        where needed to make it right-handed."""
        lt = self.ctx.lights
        _, ax, ay, az = lt.frames(li, t)
        la = np.sqrt(_dot(ax, ax))
        lb = np.sqrt(_dot(ay, ay))
        size = lt.size[li]
        sx = np.maximum(size[:, 0] * la, 1e-9 * self.scene_size)
        sy = np.maximum(size[:, 1] * lb, 1e-9 * self.scene_size)
        a, b = cv._area_light(sx, sy)
        tx, nz = _vec(ax / la[:, None]), _vec(_unit(-az))
        return a, b, tx, ch._right_handed(tx, _vec(ay / lb[:, None]), nz), nz

    def _light_motion(self, X, ex, ey, ls, p, t):
        """Moving lights: the emitted field X (5, 5, n) (frame ex, ey (3, n)) leaves the light's
        moving frame (eq. 5); p (n, 3). Returns X, changed in place."""
        lt = self.ctx.lights
        if lt.motion is None or np.all(lt.motion.static):
            return X
        r = np.flatnonzero((ls.light >= 0) & np.isfinite(ls.dist))
        r = r[~lt.motion.static[ls.light[r]]]
        if r.size == 0:
            return X
        li = ls.light[r]
        q = p[r] + ls.wi[r] * ls.dist[r][:, None]
        tm, tp = np.clip(t[r] - MOTION_H, 0, 1), np.clip(t[r] + MOTION_H, 0, 1)
        c, ax, ay, az = lt.frames(li, t[r])
        A = np.stack([ax, ay, az], -1)
        local = np.einsum("nij,nj->ni", np.linalg.pinv(A), q - c)   # pinv: zero-scaled lights
        c0, a0, b0, z0 = lt.frames(li, tm)
        c1, a1, b1, z1 = lt.frames(li, tp)
        q0 = c0 + np.einsum("nij,nj->ni", np.stack([a0, b0, z0], -1), local)
        q1 = c1 + np.einsum("nij,nj->ni", np.stack([a1, b1, z1], -1), local)
        v = _vec((q1 - q0) / np.maximum(tp - tm, 1e-12)[:, None])
        Xr = np.take(X, r, axis=2)
        cv._motion(Xr, -ch._dot(v, ex[:, r]), -ch._dot(v, ey[:, r]), 0.0, 0.0)   # from the moving frame
        X[..., r] = Xr
        return X

    def _travel_occluded(self, X, ex, ey, N, s, occ, length, edge, V=None):
        """Travel ``length`` (n,) of X (dim, dim, n) in place, frame ex, ey (3, n), with the blocker
        of summed normal moments N (9, n) (occlusion_grid.march_components) added at the fraction
        s of the way on the rows ``occ`` (n,) bool (_occluded), its edges sharp down to ``edge``
        (n,) metres (the pixel footprint there) or the voxel size, whichever is smaller: a coarse
        grid then marks more of the image as occluded (oversampling, as the paper notes) rather
        than blurring shadows. Travel composes (T(a) T(b) = T(a + b)), so X travels the whole
        length and the blocker only the rest of the way. V (3, n) or None: the blocker's world
        velocity (m per shutter unit); with the time row (dim 5) the blocker enters in its moving
        frame (cv.from_moving_frame: its spatial spectrum sheared into time), as the receiver's
        own motion does in the reflection."""
        cell = self.grid.cell
        cv._travel(X, cv._distance(length))
        r = np.flatnonzero(occ)
        if r.size == 0:
            return X
        # blocker E N E^T / (2 pi width)^2 on the frame's rows E = (ex, ey) (cv.occlusion_matrix)
        Nr, exr, eyr = np.take(N, r, axis=1), np.take(ex, r, axis=1), np.take(ey, r, axis=1)
        nx = [Nr[3 * i] * exr[0] + Nr[3 * i + 1] * exr[1] + Nr[3 * i + 2] * exr[2] for i in range(3)]
        ny = [Nr[3 * i] * eyr[0] + Nr[3 * i + 1] * eyr[1] + Nr[3 * i + 2] * eyr[2] for i in range(3)]
        e = edge[r]
        width = np.clip(np.where(np.isfinite(e), e, cell), EDGE_MIN_REL * cell, cell)
        den = (2.0 * np.pi * width) ** 2
        o00 = ch._dot(exr, nx) / den
        o11 = ch._dot(eyr, ny) / den
        o01 = 0.5 * (ch._dot(exr, ny) + ch._dot(eyr, nx)) / den
        # ... travelled the rest of the way: T(b)^T O T(b) on its spatial block O, b = (1 - s) length
        b = cv._distance((1.0 - s[r]) * length[r])
        add = {(0, 0): o00, (0, 1): o01, (1, 1): o11, (0, 2): -b * o00, (0, 3): -b * o01,
               (1, 2): -b * o01, (1, 3): -b * o11}
        bb = b * b
        add.update({(2, 2): bb * o00, (2, 3): bb * o01, (3, 3): bb * o11})
        if V is not None and X.shape[0] == 5:
            # from the blocker's moving frame: x_world = x + v t on its spatial block, then travel
            Vr = np.take(V, r, axis=1)
            vx, vy = ch._dot(Vr, exr), ch._dot(Vr, eyr)
            ox, oy = -(vx * o00 + vy * o01), -(vx * o01 + vy * o11)
            add.update({(0, 4): ox, (1, 4): oy, (2, 4): -b * ox, (3, 4): -b * oy,
                        (4, 4): vx * vx * o00 + 2.0 * vx * vy * o01 + vy * vy * o11})
        for (i, j), v in add.items():   # entries, not rows: each row's r gathered, added, put back
            for row in ((X[i, j],) if i == j else (X[i, j], X[j, i])):
                row[r] = np.take(row, r) + v
        return X

    def _lobes(self, sh):
        """Angular lobe spectra, component-first (2, 2, n): GGX (or mirror) where the specular
        share of the albedo exceeds GLOSSY_SHARE_MIN (the sharper lobe bounds the bandwidth),
        Lambert (0) otherwise. GGX lobes are isotropic (cv.brdf_ggx), mirrors infinite."""
        ld, ls_ = _luma(sh.kd), _luma(sh.ks)
        glossy = ls_ > GLOSSY_SHARE_MIN * np.maximum(ld + ls_, 1e-300)
        rough = np.sqrt(np.maximum(sh.alpha, 0.0))
        mirror = sh.mirror & glossy
        B = np.empty((2, 2, rough.size))
        B[0, 0] = np.where(mirror, np.inf, np.where(glossy, cv.brdf_ggx(rough)[:, 0, 0], 0.0))
        B[1, 1] = B[0, 0]
        B[0, 1] = np.where(mirror, np.inf, 0.0)
        B[1, 0] = B[0, 1]
        return B

    def _shape(self, rows, t):
        """World shape operators at the hits, component-first (3, 3, n), or None where no
        triangle is curved."""
        tri = rows.tri
        K = np.take(self.K_world3, tri, axis=2)
        moving = np.flatnonzero(~self.tri_still[tri])
        if moving.size:
            a, _ = self.ctx.motion.at(t[moving], rows.obj[moving])
            K[..., moving] = np.moveaxis(curvature.to_world(np.take(self.K_obj, tri[moving], axis=0), a), 0, -1)
        return K if np.any(K) else None

    def _texture(self, rows, t):
        """World tangent-plane texture spectrum as its factors (10, n) (covariance_chain.
        _texture_in_frame: C_uv's entries and the rows of J^+; 0 where untextured or not
        finite), or None when nothing is textured. All textures' tiles are looked up at once
        (the tables built once, _texture_tiles; untextured rows read the zero table)."""
        tex = self.scene.mat_diffuse_tex[rows.material]
        has = tex >= 0
        if not np.any(has):
            return None
        th, tw = np.take(self.tex_th, tex), np.take(self.tex_tw, tex)   # tex -1: the last (zero) table
        uv = rows.uv
        u = np.where(np.isfinite(uv[:, 0]), uv[:, 0], 0.0) % 1.0           # repeat wrapping, v up
        v = np.where(np.isfinite(uv[:, 1]), uv[:, 1], 0.0) % 1.0
        i = np.minimum((u * tw).astype(np.int64), tw - 1)
        j = np.minimum(((1.0 - v) * th).astype(np.int64), th - 1)
        C = np.take(self.tex_table, np.take(self.tex_off, tex) + j * tw + i, axis=0)     # (n, 4)
        tri = rows.tri
        Tf = np.concatenate([C.T, np.take(self.jp6, tri, axis=1)])      # J^+ rows: 0 untextured
        m = np.flatnonzero(has & ~self.uv_still[tri])
        if m.size:
            r0, r1 = ch.texture_rows(*self._uv_derivatives(tri[m], t[m]))
            Tf[4:7, m], Tf[7:10, m] = r0.T, r1.T
        return np.where(np.isfinite(Tf), Tf, 0.0)

    def _uv_derivatives(self, tri, t):
        """World surface derivatives (dp/du, dp/dv) (n, 3) of triangles ``tri`` (n,) at times t (n,)
        (0 where the uv map is degenerate)."""
        scene = self.scene
        verts = geometry.world_corners(scene, self.ctx.motion, tri, t)
        uv = scene.corner_uvs[tri].astype(np.float64)
        e1, e2 = verts[:, 1] - verts[:, 0], verts[:, 2] - verts[:, 0]
        du1, dv1 = uv[:, 1, 0] - uv[:, 0, 0], uv[:, 1, 1] - uv[:, 0, 1]
        du2, dv2 = uv[:, 2, 0] - uv[:, 0, 0], uv[:, 2, 1] - uv[:, 0, 1]
        det = du1 * dv2 - du2 * dv1
        ok = np.abs(det) > 1e-20
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)[:, None]
        dpdu = (dv2[:, None] * e1 - dv1[:, None] * e2) * inv
        dpdv = (du1[:, None] * e2 - du2[:, None] * e1) * inv
        return dpdu, dpdv

    def _velocity(self, rows):
        return rows.velocity if self.has_motion else None

    def _spin(self, rows, t):
        """Angular velocity (n, 3) rad per shutter unit of the hit objects (None if all are still;
        exactly 0 on still ones)."""
        m = self.ctx.motion
        if m is None or not self.has_motion:
            return None
        r = np.flatnonzero(~m.static[rows.obj])
        if r.size == 0:
            return None
        tr = t[r]
        tm, tp = np.clip(tr - MOTION_H, 0, 1), np.clip(tr + MOTION_H, 0, 1)
        a0, _ = m.at(tm, rows.obj[r])
        a1, _ = m.at(tp, rows.obj[r])
        w = _angular_velocity(a0, a1, tp - tm)
        if r.size == t.size:
            return w
        out = np.zeros((t.size, 3))
        out[r] = w
        return out

    def _lens_points(self, lens, t):
        """(n, 3) world positions of the lens samples at times t."""
        cam = self.ctx.camera
        org = np.zeros((t.size, 3))
        if cam.aperture_radius > 0:
            org[:, :2] = cam.lens_point(lens)
        if cam.moving:
            a, b = cam.to_world(t)
            return geometry.apply(a, b, org)
        a, b = cam.to_world(t[:1])                  # a still camera: one transform
        return geometry.transform_rows(org, a[0], b[0])

    def _camera_motion(self, X, ex, ey, t):
        """A moving camera: X (5, 5, n) in place into its frame (translation of the lens and turn
        of its axes); ex, ey (3, n)."""
        cam = self.ctx.camera
        if not cam.moving:
            return X
        tm, tp = np.clip(t - MOTION_H, 0, 1), np.clip(t + MOTION_H, 0, 1)
        a0, b0 = cam.to_world(tm)
        a1, b1 = cam.to_world(tp)
        span = np.maximum(tp - tm, 1e-12)[:, None]
        v = _vec((b1 - b0) / span)
        w = _vec(_angular_velocity(a0, a1, tp - tm))
        r = ch._cross(w, ch._cross(ex, ey))
        return cv._motion(X, ch._dot(v, ex), ch._dot(v, ey), ch._dot(r, ex), ch._dot(r, ey))

    def _depth(self, p, p3, t):
        """(n,) camera-space depth (m, along -Z) of points p (n, 3) (p3 the same (3, n)) at times
        t: cam.project's, under a still camera by its one inverse transform's third row only."""
        cam = self.ctx.camera
        if cam.moving:
            return cam.project(p, t)[1]
        a, o = cam.motion.inv0[0], cam.motion.trans[0, 0]
        return -((p3[0] - o[0]) * a[2, 0] + (p3[1] - o[1]) * a[2, 1] + (p3[2] - o[2]) * a[2, 2])

    def _coc(self, depth):
        """Circle-of-confusion radius (px) of points at camera-space depth (n,)."""
        cam = self.ctx.camera
        if cam.aperture_radius <= 0:
            return np.zeros(depth.shape)
        z = np.maximum(depth, 1e-9)
        return cam.pixels_per_tan * cam.aperture_radius * np.abs(1.0 / z - 1.0 / cam.focus_distance)

    def _screen_motion(self, p, v, t):
        """Length (px) of the image path of points p (n, 3) moving with v over the open shutter,
        camera motion included."""
        if not self.has_motion:
            return np.zeros(t.shape)
        cam = self.ctx.camera
        out = np.zeros(t.shape)
        # under a still camera, points that do not move stay put on the image (length 0)
        r = slice(None) if cam.moving else np.flatnonzero((v[:, 0] != 0) | (v[:, 1] != 0) | (v[:, 2] != 0))
        p, v, t = p[r], v[r], t[r]
        q0, d0 = cam.project(p - v * t[:, None], np.zeros(t.size))
        q1, d1 = cam.project(p + v * (1.0 - t)[:, None], np.ones(t.size))
        m = np.linalg.norm(q1 - q0, axis=1)
        out[r] = np.where((d0 > 0) & (d1 > 0) & np.isfinite(m), m, 0.0)
        return out


def _occluded(N, d):
    """(n,) bool: the summed normal moments N (9, n) (occlusion_grid.march_components) projected
    across the unit directions d (3, n) of their segments exceed OCCLUSION_MIN."""
    nd = [N[3 * i] * d[0] + N[3 * i + 1] * d[1] + N[3 * i + 2] * d[2] for i in range(3)]
    return (N[0] + N[4] + N[8]) - (d[0] * nd[0] + d[1] * nd[1] + d[2] * nd[2]) > OCCLUSION_MIN


def _sub_inputs(inp, m):
    """The chain inputs (CovarianceTracer._chain_inputs) of the paths m (j,) among them."""
    out = {}
    for k, a in inp.items():
        if a is None:
            out[k] = None
        elif k == "ls":
            out[k] = _take_fields(a, m, _CHAIN_LIGHT)
        elif k == "p":
            out[k] = np.take(a, m, axis=0)
        else:
            out[k] = np.take(a, m, axis=-1)
    return out


# the fields of the hit rows, shading and light samples the chain reads (_chain_inputs)
_CHAIN_ROWS = ("p", "ns", "tri", "obj", "material", "uv", "velocity")
_CHAIN_SHADING = ("kd", "ks", "alpha", "mirror")
_CHAIN_LIGHT = ("wi", "dist", "light")


def _take_fields(obj, q, names):
    """A namespace of the fields ``names`` of ``obj`` ((N, ...) arrays) at rows q (k,)."""
    return SimpleNamespace(**{k: np.take(getattr(obj, k), q, axis=0) for k in names})


def _luma(rgb):
    """(N,) luminance of (N, 3) linear RGB (column arithmetic: no multi-threaded BLAS call)."""
    return geometry.dot_rows(rgb, LUMA)


_dot = geometry.dot_rows


def _vec(a):
    """(n, 3) rows -> contiguous component-first (3, n) float64."""
    return np.ascontiguousarray(np.asarray(a, np.float64).T)


def _any(a):
    """``a``, or None when it is None or all zero."""
    return a if a is not None and np.any(a) else None


def _opt_vec(a):
    return None if a is None else _vec(a)


def _block_sums(flat, k):
    """(n, 25) sums of flat (25, n k) over consecutive groups of k paths."""
    return flat.reshape(25, -1, k).sum(axis=2).T


def _unit(a):
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)


def _angular_velocity(a0, a1, dt):
    """(n, 3) angular velocity (rad per unit time) turning the rotations of linear maps a0 into a1
    (n, 3, 3) over dt (n,): the axial vector of the skew part of rel = a1 a0^-1 (a0 = I where
    singular), with a0^-1 = [c0 c1 c2] / det by cofactors (closed form: LAPACK's batched inverse
    costs ~2 us per matrix), so rel[i, k] = a1[i] . c_k / det."""
    c = [np.cross(a0[:, 1], a0[:, 2]), np.cross(a0[:, 2], a0[:, 0]), np.cross(a0[:, 0], a0[:, 1])]
    det = _dot(a0[:, 0], c[0])
    safe = np.abs(det) > 1e-300
    if not safe.all():
        for k in range(3):
            c[k] = np.where(safe[:, None], c[k], np.eye(3)[k])
        det = np.where(safe, det, 1.0)

    def rel(i, k):
        return _dot(a1[:, i], c[k])

    w = 0.5 * np.stack([rel(2, 1) - rel(1, 2), rel(0, 2) - rel(2, 0), rel(1, 0) - rel(0, 1)], -1)
    return w / (det * np.maximum(dt, 1e-12))[:, None]


def _environment(tiles, wi, ex, ey):
    """Angular spectrum covariance (n, 2, 2) (cycles per radian, along ex, ey) of the world map
    around directions wi (n, 3) (towards the sky), for light fields leaving the sky along -wi in the
    frame (ex, ey): the map's tile covariance (cycles per uv unit, see _texture_tiles) carried to the
    sphere's tangent plane by the equirectangular map's Jacobian (u = 0.5 - phi / 2 pi,
    v = 1 - theta / pi; textures.direction_to_equirect)."""
    from .textures import direction_to_equirect
    C = _tile_lookup(tiles, direction_to_equirect(wi))
    z = np.clip(wi[:, 2], -1.0, 1.0)
    sin_t = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = np.arctan2(wi[:, 1], wi[:, 0])
    e_phi = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], -1)
    e_theta = np.stack([z * np.cos(phi), z * np.sin(phi), -sin_t], -1)
    T = ch.texture_world(C, -2.0 * np.pi * sin_t[:, None] * e_phi, -np.pi * e_theta)
    E = np.stack([ex, ey], axis=1)
    out = E @ T @ np.swapaxes(E, 1, 2)
    return np.where(np.isfinite(out), out, 0.0)


def _texture_tiles(img, tiles=TEXTURE_TILES):
    """Spectrum covariance (cycles per uv unit, (wu, wv) order, v up) of the tiles (``tiles`` per
    side, at least TEXTURE_TILE_MIN texels) of an (H, W, 3) texture's luminance: (th, tw, 2, 2), tile
    row 0 at the image top."""
    h, w = img.shape[:2]
    if h < 2 or w < 2:
        return np.zeros((1, 1, 2, 2))
    sy = min(h, max(TEXTURE_TILE_MIN, h // tiles))
    sx = min(w, max(TEXTURE_TILE_MIN, w // tiles))
    th, tw = h // sy, w // sx
    lum = np.asarray(img, np.float64)[: th * sy, : tw * sx] @ LUMA
    win = lum.reshape(th, sy, tw, sx).transpose(0, 2, 1, 3)
    C = cv.texture_covariance(win, (1.0 / h, 1.0 / w))     # rows along image y (down = -v)
    C[..., 0, 1] *= -1.0
    C[..., 1, 0] *= -1.0
    return C


def _tile_lookup(tiles, uv):
    """(n, 2, 2) tile covariances at uv (n, 2) (repeat wrapping, v up)."""
    th, tw = tiles.shape[:2]
    u = np.where(np.isfinite(uv[:, 0]), uv[:, 0], 0.0) % 1.0
    v = np.where(np.isfinite(uv[:, 1]), uv[:, 1], 0.0) % 1.0
    i = np.minimum((u * tw).astype(np.int64), tw - 1)
    j = np.minimum(((1.0 - v) * th).astype(np.int64), th - 1)
    return tiles[j, i]
