"""MODEL.md §11: the racing line itself, inside the road band.

band.py (the centerline spline, its normals, signed curvature and widths on an equal grid),
offset.py (a line as offsets along the normals: exact and linearised geometry), objectives.py
(shortest path, minimum curvature, iterated minimum curvature as sparse convex problems),
laptime.py (a line's certified §7 lap, its sensitivity to the line, the sequential convex
minimum-time route), nlp.py (the direct minimum-time route in CasADi/IPOPT), api.py
(`optimise_line`: one entry point for every objective).
"""
