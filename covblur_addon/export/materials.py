"""Materials from shader node trees, reduced to the Scene's BSDF:
(1 - w) * Lambert(diffuse) + w * GGX(specular, roughness), plus emission.

Shaders are evaluated into lobe weights (``Lobes``) that mix and add linearly:
- Diffuse BSDF: diffuse = Color.  Glossy BSDF (any distribution; Sharp = roughness 0): specular =
  Color.  Emission: emission = Color * Strength.  Mix Shader (Fac) and Add Shader combine lobes.
- Principled BSDF (documented approximation): with metallic m and dielectric reflectance
  F0 = ((IOR - 1) / (IOR + 1))^2 * 2 * Specular IOR Level, the diffuse lobe carries
  (1 - m)(1 - F0) * Base Color, the GGX lobe m * Base Color + (1 - m) F0 * Specular Tint, roughness
  = Roughness, emission = Emission Color * Emission Strength. Transmission, coat, sheen,
  subsurface and alpha are not modelled (a warning when they are non-zero).
- Colour inputs may be linked to an Image Texture (its image, in UV space) or a Checker Texture
  (baked to an image over UV space [0, 1]^2 with the node's Scale); the texture multiplies the
  diffuse colour. A linked float input uses its unlinked value, with a warning.
Anything else gives a warning naming the node and material and a grey fallback.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from ...core.build import material_fields

GREY = np.array([0.5, 0.5, 0.5])           # fallback for unsupported nodes and missing images
DEFAULT = np.array([0.8, 0.8, 0.8])        # Blender's colour for objects without a material
CHECKER_TEXELS_PER_CHECK = 8
CHECKER_MAX_SIZE = 2048


@dataclass
class Lobes:
    """Linear lobe weights: diffuse colour weight d (3,), its scalar weight wd; specular colour
    weight g (3,), scalar weight ws, roughness sum r (ws-weighted); emission e (3,); tex: texture
    index multiplying the diffuse colour (-1: none)."""
    d: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wd: float = 0.0
    g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ws: float = 0.0
    r: float = 0.0
    e: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tex: int = -1

    def scaled(self, f: float) -> "Lobes":
        return Lobes(self.d * f, self.wd * f, self.g * f, self.ws * f, self.r * f, self.e * f, self.tex)

    def plus(self, other: "Lobes", ctx=None, mat_name="") -> "Lobes":
        tex = self.tex if self.tex >= 0 else other.tex
        if self.tex >= 0 and other.tex >= 0 and self.tex != other.tex and ctx is not None:
            ctx.warn(f"material '{mat_name}': mixes two different textures, only the first is used")
        return Lobes(self.d + other.d, self.wd + other.wd, self.g + other.g, self.ws + other.ws,
                     self.r + other.r, self.e + other.e, tex)

    def row(self) -> dict:
        """The Scene's material row: diffuse, specular, roughness, specular_weight, emission, tex."""
        total = self.wd + self.ws
        w = self.ws / total if total > 0 else 0.0
        diffuse = self.d / (1 - w) if w < 1 else np.zeros(3)
        specular = self.g / w if w > 0 else np.ones(3)
        roughness = self.r / self.ws if self.ws > 0 else 0.5
        return dict(diffuse=np.clip(diffuse, 0, None), specular=np.clip(specular, 0, None),
                    roughness=float(np.clip(roughness, 0, 1)), weight=float(np.clip(w, 0, 1)),
                    emission=np.clip(self.e, 0, None), tex=int(self.tex))


def diffuse_lobes(color, tex=-1) -> Lobes:
    return Lobes(d=np.asarray(color, float), wd=1.0, tex=tex)


class MaterialTable:
    """Blender materials -> rows of the Scene's material arrays (index by name, built once)."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.rows: list[dict] = []
        self.names: list[str] = []
        self._index: dict = {}

    def index(self, mat) -> int:
        """Row of ``mat`` (a ``bpy.types.Material`` or None for Blender's default grey)."""
        key = None if mat is None else mat.name_full   # name_full: linked libraries may repeat names
        if key not in self._index:
            lobes = diffuse_lobes(DEFAULT) if mat is None else material_lobes(self.ctx, mat)
            self.rows.append(lobes.row())
            self.names.append("(default)" if mat is None else mat.name)
            self._index[key] = len(self.rows) - 1
        return self._index[key]

    def arrays(self) -> dict:
        """The Scene's mat_* fields."""
        if not self.rows:
            self.index(None)
        rows = self.rows
        return material_fields(rows, self.names)


def output_node(tree, kind: str):
    """The active output node of ``kind`` ('ShaderNodeOutputMaterial'/'...World') for Cycles."""
    getter = getattr(tree, "get_output_node", None)
    if getter is not None:
        for target in ("CYCLES", "ALL"):
            node = getter(target)
            if node is not None:
                return node
    outs = [n for n in tree.nodes if n.bl_idname == kind]
    active = [n for n in outs if getattr(n, "is_active_output", False)]
    return (active or outs or [None])[0]


def linked_node(socket):
    """(node, from_socket) feeding ``socket`` through reroutes, or (None, None)."""
    while socket.is_linked:
        link = socket.links[0]
        if not link.is_valid or link.is_muted:
            return None, None
        node = link.from_node
        if node.bl_idname == "NodeReroute":
            socket = node.inputs[0]
            continue
        if node.mute:
            return None, None
        return node, link.from_socket
    return None, None


def material_lobes(ctx, mat) -> Lobes:
    """Evaluate material ``mat``'s surface shader into ``Lobes`` (warnings to ``ctx``)."""
    tree = mat.node_tree
    if tree is None or (bpy.app.version < (5, 0, 0) and not mat.use_nodes):
        lobes = diffuse_lobes(np.array(mat.diffuse_color[:3]))
        metallic, rough = float(mat.metallic), float(mat.roughness)
        return _dielectric_metal(lobes.d, metallic, rough, 0.04, np.ones(3), -1)
    out = output_node(tree, "ShaderNodeOutputMaterial")
    if out is None:
        ctx.warn(f"material '{mat.name}': no Material Output node, rendered black")
        return Lobes()
    for name in ("Volume", "Displacement"):
        sock = out.inputs.get(name)
        if sock is not None and sock.is_linked:
            ctx.warn(f"material '{mat.name}': {name.lower()} is not supported, skipped")
    node, _ = linked_node(out.inputs["Surface"])
    if node is None:
        return Lobes()
    return _shader(ctx, mat.name, node, depth=0)


def _shader(ctx, mat_name: str, node, depth: int) -> Lobes:
    kind = node.bl_idname
    if depth > 32:
        ctx.warn(f"material '{mat_name}': shader nesting too deep at node '{node.name}'")
        return diffuse_lobes(GREY)
    if kind == "ShaderNodeBsdfDiffuse":
        color, tex = color_input(ctx, mat_name, node.inputs["Color"])
        return diffuse_lobes(color, tex)
    if kind in ("ShaderNodeBsdfGlossy", "ShaderNodeBsdfAnisotropic"):
        color, tex = color_input(ctx, mat_name, node.inputs["Color"])
        if tex >= 0:
            ctx.warn(f"material '{mat_name}': texture on glossy colour of '{node.name}' is not "
                     "supported, its mean colour is used")
            color = ctx.textures[tex].reshape(-1, 3).mean(axis=0)
        sharp = getattr(node, "distribution", "") == "SHARP"
        rough = 0.0 if sharp else float_input(ctx, mat_name, node.inputs["Roughness"])
        return Lobes(g=np.asarray(color, float), ws=1.0, r=rough)
    if kind == "ShaderNodeEmission":
        color, tex = color_input(ctx, mat_name, node.inputs["Color"])
        if tex >= 0:
            ctx.warn(f"material '{mat_name}': texture on emission colour of '{node.name}' is not "
                     "supported, its mean colour is used")
            color = ctx.textures[tex].reshape(-1, 3).mean(axis=0)
        return Lobes(e=np.asarray(color, float) * float_input(ctx, mat_name, node.inputs["Strength"]))
    if kind == "ShaderNodeBsdfPrincipled":
        return _principled(ctx, mat_name, node)
    if kind in ("ShaderNodeMixShader", "ShaderNodeAddShader"):
        a_sock, b_sock = (node.inputs[1], node.inputs[2]) if kind == "ShaderNodeMixShader" else node.inputs[:2]
        a_node, _ = linked_node(a_sock)
        b_node, _ = linked_node(b_sock)
        a = _shader(ctx, mat_name, a_node, depth + 1) if a_node else Lobes()
        b = _shader(ctx, mat_name, b_node, depth + 1) if b_node else Lobes()
        if kind == "ShaderNodeAddShader":
            return a.plus(b, ctx, mat_name)
        fac = float(np.clip(float_input(ctx, mat_name, node.inputs["Fac"]), 0, 1))
        return a.scaled(1 - fac).plus(b.scaled(fac), ctx, mat_name)
    ctx.warn(f"material '{mat_name}': node '{node.name}' ({kind}) is not supported, grey used")
    return diffuse_lobes(GREY)


def _dielectric_metal(base, metallic, rough, f0, tint, tex, spec_base=None) -> Lobes:
    """Lobes of a dielectric/metal blend; ``spec_base`` (default ``base``) colours the metal."""
    base = np.asarray(base, float)
    spec_base = base if spec_base is None else np.asarray(spec_base, float)
    m = float(np.clip(metallic, 0, 1))
    wd = (1 - m) * (1 - f0)
    return Lobes(d=wd * base, wd=wd, g=m * spec_base + (1 - m) * f0 * np.asarray(tint, float),
                 ws=m + (1 - m) * f0, r=(m + (1 - m) * f0) * float(rough), tex=tex)


def _principled(ctx, mat_name: str, node) -> Lobes:
    inputs = node.inputs
    base, tex = color_input(ctx, mat_name, inputs["Base Color"])
    metallic = float_input(ctx, mat_name, inputs["Metallic"])
    rough = float_input(ctx, mat_name, inputs["Roughness"])
    ior = float_input(ctx, mat_name, inputs["IOR"]) if "IOR" in inputs else 1.5
    level = float_input(ctx, mat_name, inputs["Specular IOR Level"]) if "Specular IOR Level" in inputs else 0.5
    f0 = float(np.clip(((ior - 1) / (ior + 1)) ** 2 * 2 * level, 0, 1))
    tint = np.ones(3)
    if "Specular Tint" in inputs and inputs["Specular Tint"].type == "RGBA":
        tint, _ = color_input(ctx, mat_name, inputs["Specular Tint"])
    # the specular lobe cannot be textured: a textured metal uses the texture's mean colour
    spec_base = base if tex < 0 else base * ctx.textures[tex].reshape(-1, 3).mean(axis=0)
    lobes = _dielectric_metal(base, metallic, rough, f0, tint, tex, spec_base)
    for name in ("Transmission Weight", "Coat Weight", "Sheen Weight", "Subsurface Weight"):
        if name in inputs and (inputs[name].is_linked or float(inputs[name].default_value) > 0):
            ctx.warn(f"material '{mat_name}': Principled '{name}' is not supported, ignored")
    if "Alpha" in inputs and (inputs["Alpha"].is_linked or float(inputs["Alpha"].default_value) < 1):
        ctx.warn(f"material '{mat_name}': Principled alpha is not supported, rendered opaque")
    if "Emission Color" in inputs:
        ecol, etex = color_input(ctx, mat_name, inputs["Emission Color"])
        if etex >= 0:
            ecol = ctx.textures[etex].reshape(-1, 3).mean(axis=0)
        lobes.e = np.asarray(ecol, float) * float_input(ctx, mat_name, inputs["Emission Strength"])
    return lobes


def float_input(ctx, mat_name: str, socket) -> float:
    """The value of a float socket; a linked socket uses its unlinked value, with a warning."""
    node, _ = linked_node(socket)
    if node is not None:
        ctx.warn(f"material '{mat_name}': node '{node.name}' ({node.bl_idname}) driving "
                 f"'{socket.name}' is not supported, its unlinked value is used")
    return float(socket.default_value)


def color_input(ctx, mat_name: str, socket):
    """(rgb (3,) float64, texture index or -1) of a colour socket (see the module docstring)."""
    node, _ = linked_node(socket)
    if node is None:
        return np.array(socket.default_value[:3], float), -1
    if node.bl_idname == "ShaderNodeTexImage":
        tex = image_texture(ctx, mat_name, node)
        return (np.ones(3), tex) if tex >= 0 else (GREY.copy(), -1)
    if node.bl_idname == "ShaderNodeTexChecker":
        return np.ones(3), checker_texture(ctx, mat_name, node)
    ctx.warn(f"material '{mat_name}': node '{node.name}' ({node.bl_idname}) on '{socket.name}' "
             "is not supported, grey used")
    return GREY.copy(), -1


def _warn_vector(ctx, mat_name, node):
    vec, out = linked_node(node.inputs["Vector"])
    uv = vec is not None and (vec.bl_idname == "ShaderNodeUVMap"
                              or (vec.bl_idname == "ShaderNodeTexCoord" and out.name == "UV"))
    if vec is not None and not uv:
        ctx.warn(f"material '{mat_name}': texture coordinates from '{vec.name}' on '{node.name}' "
                 "are not supported, the active UV map is used")


def image_pixels(image) -> np.ndarray | None:
    """(H, W, 3) float32 linear RGB of a Blender image, row 0 = top, or None if it has no pixels
    (missing file). Byte images in sRGB are linearised; float images are linear already."""
    w, h = image.size
    if w == 0 or h == 0:
        return None
    channels = image.channels
    buf = np.empty(w * h * channels, np.float32)
    image.pixels.foreach_get(buf)
    px = buf.reshape(h, w, channels)[::-1]
    if channels >= 3:
        rgb = px[..., :3]
    else:
        rgb = np.repeat(px[..., :1], 3, axis=2)
    colorspace = image.colorspace_settings.name
    if not image.is_float and colorspace in ("sRGB", "sRGB 2.2"):
        rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return np.ascontiguousarray(rgb, np.float32)


def image_texture(ctx, mat_name: str, node, what: str = "material") -> int:
    """Texture index of an Image/Environment Texture node's image, or -1 with a warning."""
    image = node.image
    owner = f"{what} '{mat_name}'"
    if image is None:
        ctx.warn(f"{owner}: image node '{node.name}' has no image, grey used")
        return -1
    key = ("image", image.name_full)
    if key in ctx.texture_cache:
        return ctx.texture_cache[key]
    if node.inputs.get("Vector") is not None:
        _warn_vector(ctx, mat_name, node)
    if image.source in ("TILED", "MOVIE", "SEQUENCE"):
        ctx.warn(f"{owner}: image '{image.name}' is a {image.source.lower()} image, only its first "
                 "tile or frame is used")
    pixels = image_pixels(image)
    if pixels is None:
        ctx.warn(f"{owner}: image '{image.name}' ({image.filepath}) could not be loaded, grey used")
        return -1
    return ctx.add_texture(key, pixels)


def checker_pixels(color1, color2, scale: float) -> np.ndarray:
    """Blender's checker pattern over UV [0, 1]^2 at ``scale`` checks per unit, (N, N, 3) float32,
    row 0 = top (v = 1). Cycles: colour1 where floor(u*s) and floor(v*s) differ in parity."""
    n = int(np.clip(np.ceil(abs(scale) * CHECKER_TEXELS_PER_CHECK), 16, CHECKER_MAX_SIZE))
    c = (np.arange(n) + 0.5) / n
    p = c * scale * 0.999999 + 0.000001
    xi = np.abs(np.floor(p)).astype(np.int64) % 2
    yi = xi[::-1]                                   # row 0 is v close to 1
    first = xi[None, :] != yi[:, None]
    return np.where(first[..., None], np.asarray(color1, np.float32), np.asarray(color2, np.float32))


def checker_texture(ctx, mat_name: str, node) -> int:
    """Texture index of a Checker Texture node baked over UV space."""
    c1, t1 = color_input(ctx, mat_name, node.inputs["Color1"])
    c2, t2 = color_input(ctx, mat_name, node.inputs["Color2"])
    scale = float_input(ctx, mat_name, node.inputs["Scale"])
    _warn_vector(ctx, mat_name, node)
    key = ("checker", tuple(np.round(c1, 6)), tuple(np.round(c2, 6)), round(scale, 6))
    if key in ctx.texture_cache:
        return ctx.texture_cache[key]
    return ctx.add_texture(key, checker_pixels(c1, c2, scale))
