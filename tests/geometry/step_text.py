"""Minimal AP214 STEP text for test solids (a box, a cylinder), written from scratch here so
the STEP tests need no CAD files. Lengths in mm (the file declares SI_UNIT(.MILLI.,.METRE.))."""

from __future__ import annotations

from collections.abc import Callable


class _Writer:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def add(self, text: str) -> str:
        self.lines.append(text)
        ref = f"#{len(self.lines)}"
        self.lines[-1] = f"{ref}={text};"
        return ref

    def point(self, p: tuple[float, float, float]) -> str:
        return self.add(f"CARTESIAN_POINT('',({','.join(_f(x) for x in p)}))")

    def direction(self, d: tuple[float, float, float]) -> str:
        return self.add(f"DIRECTION('',({','.join(_f(x) for x in d)}))")

    def axis(self, o: tuple[float, float, float], z: tuple[float, float, float],
             x: tuple[float, float, float]) -> str:
        return self.add(f"AXIS2_PLACEMENT_3D('',{self.point(o)},{self.direction(z)},"
                        f"{self.direction(x)})")


def _f(x: float) -> str:
    s = repr(float(x))
    return s if ("e" in s or "." in s) else s + "."


def _document(build: Callable[[_Writer], str], name: str) -> str:
    w = _Writer()
    shell = build(w)
    brep = w.add(f"MANIFOLD_SOLID_BREP('{name}',{shell})")
    mm = w.add("( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT(.MILLI.,.METRE.) )")
    rad = w.add("( NAMED_UNIT(*) PLANE_ANGLE_UNIT() SI_UNIT($,.RADIAN.) )")
    sr = w.add("( NAMED_UNIT(*) SI_UNIT($,.STERADIAN.) SOLID_ANGLE_UNIT() )")
    unc = w.add(f"UNCERTAINTY_MEASURE_WITH_UNIT(LENGTH_MEASURE(1.E-07),{mm},"
                "'distance_accuracy_value','confusion accuracy')")
    ctx = w.add(f"( GEOMETRIC_REPRESENTATION_CONTEXT(3) "
                f"GLOBAL_UNCERTAINTY_ASSIGNED_CONTEXT(({unc}))"
                f" GLOBAL_UNIT_ASSIGNED_CONTEXT(({mm},{rad},{sr})) REPRESENTATION_CONTEXT('',''))")
    origin = w.axis((0, 0, 0), (0, 0, 1), (1, 0, 0))
    rep = w.add(f"ADVANCED_BREP_SHAPE_REPRESENTATION('',({brep},{origin}),{ctx})")
    app = w.add("APPLICATION_CONTEXT('automotive design')")
    w.add(f"APPLICATION_PROTOCOL_DEFINITION('international standard','automotive_design',"
          f"2000,{app})")
    pctx = w.add(f"PRODUCT_CONTEXT('',{app},'mechanical')")
    prod = w.add(f"PRODUCT('{name}','{name}','',({pctx}))")
    form = w.add(f"PRODUCT_DEFINITION_FORMATION('','',{prod})")
    dctx = w.add(f"PRODUCT_DEFINITION_CONTEXT('part definition',{app},'design')")
    pdef = w.add(f"PRODUCT_DEFINITION('design','',{form},{dctx})")
    pds = w.add(f"PRODUCT_DEFINITION_SHAPE('','',{pdef})")
    w.add(f"SHAPE_DEFINITION_REPRESENTATION({pds},{rep})")
    head = ["ISO-10303-21;", "HEADER;", f"FILE_DESCRIPTION(('{name}'),'2;1');",
            f"FILE_NAME('{name}.step','2026-01-01T00:00:00',(''),(''),'cellsvc tests','',"
            "'');", "FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));", "ENDSEC;",
            "DATA;"]
    return "\n".join([*head, *w.lines, "ENDSEC;", "END-ISO-10303-21;", ""])


def box_step(size: tuple[float, float, float] = (40.0, 30.0, 20.0), name: str = "box") -> str:
    """An axis-aligned box [0, size] (mm) as a B-rep of six planar faces."""
    sx, sy, sz = size

    def build(w: _Writer) -> str:
        corners = [(sx * (i & 1), sy * ((i >> 1) & 1), sz * ((i >> 2) & 1)) for i in range(8)]
        verts = [w.add(f"VERTEX_POINT('',{w.point(c)})") for c in corners]
        # each face's corners counter-clockwise seen from outside, with its outward normal
        faces = [((0, 2, 3, 1), (0, 0, -1)), ((4, 5, 7, 6), (0, 0, 1)),
                 ((0, 1, 5, 4), (0, -1, 0)), ((2, 6, 7, 3), (0, 1, 0)),
                 ((0, 4, 6, 2), (-1, 0, 0)), ((1, 3, 7, 5), (1, 0, 0))]
        edges: dict[tuple[int, int], str] = {}

        def edge(i: int, j: int) -> tuple[str, bool]:
            a, b = min(i, j), max(i, j)
            if (a, b) not in edges:
                d = [corners[b][k] - corners[a][k] for k in range(3)]
                n = sum(x * x for x in d) ** 0.5
                vec = w.add(f"VECTOR('',{w.direction(tuple(x / n for x in d))},{_f(n)})")
                line = w.add(f"LINE('',{w.point(corners[a])},{vec})")
                edges[(a, b)] = w.add(f"EDGE_CURVE('',{verts[a]},{verts[b]},{line},.T.)")
            return edges[(a, b)], i < j

        out = []
        for quad, normal in faces:
            oes = []
            for k in range(4):
                e, fwd = edge(quad[k], quad[(k + 1) % 4])
                oes.append(w.add(f"ORIENTED_EDGE('',*,*,{e},{'.T.' if fwd else '.F.'})"))
            loop = w.add(f"EDGE_LOOP('',({','.join(oes)}))")
            bound = w.add(f"FACE_OUTER_BOUND('',{loop},.T.)")
            c0, c1 = corners[quad[0]], corners[quad[1]]
            d = [c1[k] - c0[k] for k in range(3)]
            n = sum(x * x for x in d) ** 0.5
            plane = w.add(f"PLANE('',{w.axis(c0, normal, tuple(x / n for x in d))})")
            out.append(w.add(f"ADVANCED_FACE('',({bound}),{plane},.T.)"))
        return w.add(f"CLOSED_SHELL('',({','.join(out)}))")

    return _document(build, name)


def cylinder_step(radius: float = 25.0, height: float = 40.0, name: str = "cylinder") -> str:
    """A cylinder about +z from z=0 to height (mm): two discs and a lateral face with a seam."""

    def build(w: _Writer) -> str:
        r, h = radius, height
        v0 = w.add(f"VERTEX_POINT('',{w.point((r, 0, 0))})")
        v1 = w.add(f"VERTEX_POINT('',{w.point((r, 0, h))})")
        c_bot = w.add(f"CIRCLE('',{w.axis((0, 0, 0), (0, 0, 1), (1, 0, 0))},{_f(r)})")
        c_top = w.add(f"CIRCLE('',{w.axis((0, 0, h), (0, 0, 1), (1, 0, 0))},{_f(r)})")
        e_bot = w.add(f"EDGE_CURVE('',{v0},{v0},{c_bot},.T.)")
        e_top = w.add(f"EDGE_CURVE('',{v1},{v1},{c_top},.T.)")
        vec = w.add(f"VECTOR('',{w.direction((0, 0, 1))},{_f(h)})")
        seam_line = w.add(f"LINE('',{w.point((r, 0, 0))},{vec})")
        seam = w.add(f"EDGE_CURVE('',{v0},{v1},{seam_line},.T.)")

        def face(oriented: list[tuple[str, bool]], surface: str) -> str:
            oes = [w.add(f"ORIENTED_EDGE('',*,*,{e},{'.T.' if f else '.F.'})")
                   for e, f in oriented]
            loop = w.add(f"EDGE_LOOP('',({','.join(oes)}))")
            bound = w.add(f"FACE_OUTER_BOUND('',{loop},.T.)")
            return w.add(f"ADVANCED_FACE('',({bound}),{surface},.T.)")

        bottom = face([(e_bot, False)],
                      w.add(f"PLANE('',{w.axis((0, 0, 0), (0, 0, -1), (1, 0, 0))})"))
        top = face([(e_top, True)], w.add(f"PLANE('',{w.axis((0, 0, h), (0, 0, 1), (1, 0, 0))})"))
        side = face([(e_bot, True), (seam, True), (e_top, False), (seam, False)],
                    w.add(f"CYLINDRICAL_SURFACE('',{w.axis((0, 0, 0), (0, 0, 1), (1, 0, 0))},"
                          f"{_f(r)})"))
        return w.add(f"CLOSED_SHELL('',({bottom},{top},{side}))")

    return _document(build, name)
