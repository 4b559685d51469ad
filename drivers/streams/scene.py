"""``/cell/scene``: the cell as a Foxglove ``SceneUpdate`` (the SDK's schema), built from plain
data: the controller's status snapshot (a dict) and the cell's layout (a dict, see
``runtime.hmi.feed.cell_layout``). In the robot base frame (``base``, metres, z up):

- ``robot_base`` (grey cylinder at the origin), ``pick`` (the pick point, orange);
- ``box/<name>``: each placing box, coloured by its fill (green empty -> red full), the chosen
  box (the one the robot is placing into, else the last one chosen) outlined in yellow, with a
  label ``name fill/capacity``;
- ``tcp``: the robot's TCP (blue sphere);
- ``operator``: the operator's centroid (magenta sphere, absent without a fresh estimate) with
  the safety distances around it as translucent discs on the floor (one per distance of the
  layout, the nearest the most opaque).

Every entity has lifetime 0 (kept until replaced). Nothing here imports ``runtime``.
"""

from __future__ import annotations

from collections.abc import Sequence

from foxglove import messages as fm

TOPIC = "/cell/scene"
FRAME = "base"
BOX_SIZE_M = (0.30, 0.22, 0.14)  # drawn size of a placing box (not in the cell file)


def _mm(v: float) -> float:
    return round(float(v), 3)  # drawn to the millimetre (compresses much better)


def _pose(x: float, y: float, z: float) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=_mm(x), y=_mm(y), z=_mm(z)),
                   orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


def fill_color(fill: int, capacity: int) -> tuple[float, float, float]:
    """Green (empty) through yellow to red (full)."""
    f = 0.0 if capacity <= 0 else min(1.0, max(0.0, fill / capacity))
    return (min(1.0, 2.0 * f), min(1.0, 2.0 * (1.0 - f)), 0.1)


def chosen_box(snapshot: dict) -> str | None:
    return snapshot.get("box") or snapshot.get("last_box")


def _entity(eid: str, stamp: fm.Timestamp | None, **prims) -> fm.SceneEntity:
    # no timestamp: with lifetime 0 and the base frame as the root, the message's log time
    # says when (and an entity timestamp would cost ~10 bytes per entity per message)
    return fm.SceneEntity(frame_id=FRAME, id=eid, **prims)


def static_entities(layout: dict, stamp: fm.Timestamp) -> list[fm.SceneEntity]:
    """The robot base and the pick point."""
    base = layout.get("robot_base_m", (0.0, 0.0, 0.0))
    pick = layout.get("pick_m")
    out = [_entity("robot_base", stamp, cylinders=[fm.CylinderPrimitive(
        pose=_pose(base[0], base[1], base[2] + 0.05), size=fm.Vector3(x=0.2, y=0.2, z=0.1),
        bottom_scale=1.0, top_scale=1.0, color=_color(0.45, 0.45, 0.5))])]
    if pick is not None:
        out.append(_entity("pick", stamp, spheres=[fm.SpherePrimitive(
            pose=_pose(*pick), size=fm.Vector3(x=0.08, y=0.08, z=0.08),
            color=_color(1.0, 0.55, 0.0))], texts=[fm.TextPrimitive(
                pose=_pose(pick[0], pick[1], pick[2] + 0.08), billboard=True, font_size=14.0,
                scale_invariant=True, color=_color(1, 1, 1), text="pick")]))
    return out


def box_entities(snapshot: dict, layout: dict, stamp: fm.Timestamp) -> list[fm.SceneEntity]:
    """Each placing box with its fill, the chosen one outlined."""
    fills = {b["name"]: b for b in snapshot.get("boxes") or []}
    chosen = chosen_box(snapshot)
    sx, sy, sz = BOX_SIZE_M
    out = []
    for b in layout.get("boxes", []):
        name, (x, y, z) = b["name"], b["position_m"]
        st = fills.get(name, {})
        fill, cap = int(st.get("fill", 0)), int(st.get("capacity", b.get("capacity", 0)))
        r, g, bl = fill_color(fill, cap)
        cubes = [fm.CubePrimitive(pose=_pose(x, y, z - sz / 2), size=fm.Vector3(x=sx, y=sy, z=sz),
                                  color=_color(r, g, bl, 0.8))]
        if name == chosen:  # a yellow frame around the chosen box
            cubes.append(fm.CubePrimitive(pose=_pose(x, y, z - sz / 2),
                                          size=fm.Vector3(x=sx + 0.06, y=sy + 0.06, z=sz + 0.02),
                                          color=_color(1.0, 0.95, 0.0, 0.35)))
        out.append(_entity(f"box/{name}", stamp, cubes=cubes, texts=[fm.TextPrimitive(
            pose=_pose(x, y, z + 0.06), billboard=True, font_size=14.0, scale_invariant=True,
            color=_color(1, 1, 1), text=f"{name} {fill}/{cap}" + (" *" if name == chosen
                                                                     else ""))],
            metadata=[fm.KeyValuePair(key="chosen", value=str(name == chosen).lower())]))
    return out


def dynamic_entities(snapshot: dict, layout: dict, stamp: fm.Timestamp
                     ) -> tuple[list[fm.SceneEntity], list[str]]:
    """The TCP and the operator with the safety distances (and the ids to delete: the operator
    when there is no fresh estimate)."""
    out, gone = [], []
    x_r = snapshot.get("x_r_m")
    if x_r is not None:
        out.append(_entity("tcp", stamp, spheres=[fm.SpherePrimitive(
            pose=_pose(*x_r), size=fm.Vector3(x=0.07, y=0.07, z=0.07),
            color=_color(0.15, 0.45, 1.0))]))
    x_h = snapshot.get("x_h_m")
    if x_h is None:
        gone.append("operator")
    else:
        rings: Sequence[float] = layout.get("safety_distances_m") or ()
        discs = [fm.CylinderPrimitive(pose=_pose(x_h[0], x_h[1], 0.002 * (i + 1)),
                                      size=fm.Vector3(x=2 * d, y=2 * d, z=0.002),
                                      bottom_scale=1.0, top_scale=1.0,
                                      color=_color(1.0, 0.2, 0.2, 0.10 + 0.06 * (len(rings) - i)))
                 for i, d in enumerate(sorted(rings, reverse=True))]
        out.append(_entity("operator", stamp, spheres=[fm.SpherePrimitive(
            pose=_pose(*x_h), size=fm.Vector3(x=0.3, y=0.3, z=0.3),
            color=_color(0.9, 0.1, 0.8))], cylinders=discs))
    return out, gone


def scene_update(snapshot: dict, layout: dict, stamp_ns: int, *, full: bool = True
                 ) -> fm.SceneUpdate:
    """The scene now: the moving parts, and with ``full`` also the base, the pick point and
    the boxes (a recording sends those when they change and every few seconds)."""
    stamp = fm.Timestamp(int(stamp_ns // 1_000_000_000), int(stamp_ns % 1_000_000_000))
    ents, gone = dynamic_entities(snapshot, layout, stamp)
    if full:
        ents = static_entities(layout, stamp) + box_entities(snapshot, layout, stamp) + ents
    dels = [fm.SceneEntityDeletion(timestamp=stamp, type=fm.SceneEntityDeletionType.MatchingId,
                                   id=i) for i in gone]
    return fm.SceneUpdate(entities=ents, deletions=dels)


def schema():
    """The SDK's schema of ``foxglove.SceneUpdate`` (protobuf)."""
    return fm.SceneUpdate.get_schema()
