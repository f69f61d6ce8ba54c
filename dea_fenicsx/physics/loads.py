"""Conservative moments and follower pressure: their potentials in UFL (docs/model.md, Loads).

Both loads are written as a potential :math:`\\Pi_{ext}` added to the plate's energy, so
the residual and the (symmetric) tangent, load stiffness included, come from
``ufl.derivative`` like the rest of the model.  Both are scaled by the load factor
:math:`s`.

**Moment about a fixed axis.**  A moment vector :math:`M` [N m, or N m/m along an edge]
is a moment of magnitude :math:`|M|` about the fixed unit axis :math:`e = M/|M|`, with the
potential :math:`-s|M|\\theta`, :math:`\\theta` the rotation angle of the director frame
about :math:`e`.  With :math:`F_0 = [r_{,x}, r_{,y}, r_{,z}]` the mid-surface deformation
gradient (the ANCF's nodal gradients; Lagrange: :math:`[\\nabla r_0, d]`) and
:math:`(a, b)` an orthonormal pair normal to :math:`e` with :math:`b = e\\times a`, the
frame's projection on the plane normal to :math:`e` is the 2x2 map
:math:`G = [[a\\cdot F_0 a, a\\cdot F_0 b], [b\\cdot F_0 a, b\\cdot F_0 b]]`, and its
rotation (the polar angle) is the argument of the phasor
:math:`\\zeta = (G_{00} + G_{11}) + i(G_{10} - G_{01})`.  For a rotation about :math:`e`,
:math:`F_0 = R_e(\\theta)`, :math:`\\zeta = 2e^{i\\theta}` exactly; :math:`\\arg\\zeta`
does not depend on the choice of :math:`a` (2D rotations commute).  To roll up beyond
:math:`\\pm\\pi` the angle is unwrapped against the last accepted state
:math:`\\zeta_p` (the Function ``w_prev``, updated by :meth:`FollowerLoads.accept` after
each accepted step):

.. math::  \\theta = \\theta_p + \\operatorname{atan2}(\\operatorname{Im}\\,\\zeta\\bar\\zeta_p,
           \\operatorname{Re}\\,\\zeta\\bar\\zeta_p),

exact as long as one step rotates less than :math:`\\pi`.  :math:`\\theta_p` is a
constant of the step: it changes the energy, not the residual nor the tangent, and is
kept as one number per load (for an edge, :math:`\\int |m|\\theta_p\\, ds`).

**Follower pressure.**  A uniform pressure :math:`p` [Pa] on the current mid-surface has
the potential :math:`-s p V` with the enclosed volume (w.r.t. the reference plane)

.. math::  V = \\frac13 \\int_A r_0\\cdot(r_{0,x}\\times r_{0,y})\\, dA,

whose variation is :math:`\\delta V = \\int_A \\delta r_0\\cdot(r_{0,x}\\times r_{0,y})\\,dA`
(the follower pressure :math:`p\\, n\\, da`) plus a boundary term
:math:`\\frac13\\oint (\\ldots)\\,\\delta r_0`, which vanishes where :math:`r_0` is held:
the pressure is exactly a follower pressure only if the whole boundary is held
(clamped or pinned; ``base.scene`` refuses other boundaries).
"""

from __future__ import annotations

import numpy as np
import ufl

from dea_fenicsx.physics import jit


def axis_pair(moment) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(e, a, b, |M|): the unit axis of a moment vector and an orthonormal pair (a, b) normal
    to it with b = e x a (a from the coordinate axis least aligned with e)."""
    m = np.asarray(moment, dtype=float)
    mag = float(np.linalg.norm(m))
    if not mag > 0:
        raise ValueError(f"a moment needs a non-zero vector, got {list(m)}")
    e = m / mag
    k = int(np.argmin(np.abs(e)))
    a = np.eye(3)[k] - e[k] * e
    a /= np.linalg.norm(a)
    return e, a, np.cross(e, a), mag


def frame_gradient(r0, d):
    """The mid-surface deformation gradient :math:`F_0 = [r_{0,x}, r_{0,y}, d]` (UFL)."""
    g = ufl.grad(r0)
    return ufl.as_matrix([[g[i, 0], g[i, 1], d[i]] for i in range(3)])


def phasor(F0, a, b):
    """(Re, Im) of :math:`\\zeta = (G_{00} + G_{11}) + i(G_{10} - G_{01})`, the rotation phasor
    of the projection :math:`G` of :math:`F_0` on the plane spanned by (a, b)."""
    a, b = ufl.as_vector(list(a)), ufl.as_vector(list(b))
    Fa, Fb = F0 * a, F0 * b
    return ufl.dot(a, Fa) + ufl.dot(b, Fb), ufl.dot(b, Fa) - ufl.dot(a, Fb)


def angle_increment(z, zp):
    """:math:`\\operatorname{atan2}(\\operatorname{Im}\\,\\zeta\\bar\\zeta_p,
    \\operatorname{Re}\\,\\zeta\\bar\\zeta_p)`: the rotation from the phasor ``zp`` to ``z``
    in (-pi, pi] (UFL)."""
    re = z[0] * zp[0] + z[1] * zp[1]
    im = z[1] * zp[0] - z[0] * zp[1]
    return ufl.atan2(im, re)


def enclosed_volume(r0):
    """:math:`\\frac13 r_0\\cdot(r_{0,x}\\times r_{0,y})`, the density of the volume enclosed
    by the mid-surface and the cone to the origin, per reference area (UFL)."""
    g = ufl.grad(r0)
    a1 = ufl.as_vector([g[i, 0] for i in range(3)])
    a2 = ufl.as_vector([g[i, 1] for i in range(3)])
    return ufl.dot(r0, ufl.cross(a1, a2)) / 3


class FollowerLoads:
    """The potentials of the moments and pressures of a :class:`forms.PlateModel`.

    Args:
        space: the ``kinematics.PlateSpace``.
        load_factor: the model's load factor (``fem.Constant``).
        moments: ``[(kind, where, M)]``: kind 'point' (where = vertex (x, y)) or 'edge'
            (where = facet indices), M the moment vector [N m or N m/m].
        pressures: ``[p]`` [Pa], applied on the whole mid-surface.
        metadata: the quadrature metadata of the forms.
        tags_in_use: the (facets, tag) of the model's facet meshtags (its edge
            tractions): an edge moment on the same facets shares the tag, others get new
            tags above them.

    ``facet_tags`` (list of (facets, tag), the new ones) are to be added to the model's
    facet meshtags;
    :meth:`work` is then the UFL external work :math:`s(\\sum |M|\\theta + \\sum p V)`.
    """

    def __init__(self, space, load_factor, moments, pressures, metadata, tags_in_use=()):
        import dolfinx.fem as fem

        if moments and space.variant == "membrane":
            raise ValueError("a moment load needs a director: the membrane has none (use the "
                             "'ancf' or 'lagrange' plate)")
        if any(k == "point" for k, _, _ in moments) and space.variant != "ancf":
            raise ValueError("a point moment needs the ANCF's nodal gradients; on the "
                             f"{space.variant} plate use an edge moment")
        self.space, self.load_factor, self.md = space, load_factor, metadata
        self.moments, self.pressures = list(moments), [float(p) for p in pressures]
        msh = space.mesh
        self.w_prev = fem.Function(space.W, name="w_prev")
        self.facet_tags = []
        self._vertex_entities = []
        self._terms = []  # (measure id kind, tag, axis pair, magnitude)
        self.offsets = []  # fem.Constant: theta_p (point) or int |m| theta_p ds (edge)
        tag_v = 1
        used = list(tags_in_use)
        tag_f = 1 + max((t for _, t in used), default=0)
        for kind, where, M in self.moments:
            _, a, b, mag = axis_pair(M)
            if kind == "point":
                self._vertex_entities.append((tag_v, _vertex_cell(msh, where)))
                self._terms.append(("dP", tag_v, a, b, mag))
                tag_v += 1
            else:
                facets = np.sort(np.asarray(where, dtype=np.int32))
                tag = next((t for f, t in used if np.array_equal(np.sort(f), facets)), None)
                if tag is None:
                    if any(np.intersect1d(f, facets).size for f, _ in used):
                        raise ValueError("an edge moment must act on a whole edge of the "
                                         "domain, not on part of another load's edge")
                    tag, tag_f = tag_f, tag_f + 1
                    self.facet_tags.append((facets, tag))
                    used.append((facets, tag))
                self._terms.append(("ds", tag, a, b, mag))
            self.offsets.append(fem.Constant(msh, 0.0))
        self._increment_forms = None
        self._edge_length = {}
        self.reset()

    def reset(self) -> None:
        """Back to the reference state as the last accepted one: no rotation, offsets 0."""
        space = self.space
        saved = space.q.x.array.copy()
        space.set_affine(np.eye(3))
        self.w_prev.x.array[:] = space.w.x.array
        space.q.x.array[:] = saved
        space.prolong()
        for off in self.offsets:
            off.value = 0.0

    def _integrals(self, ds):
        """(work, [increment integrals]) of the moments, without the load factor."""
        msh = self.space.mesh
        r0, d = self.space.fields
        rp, dp = ufl.split(self.w_prev) if self.space.variant != "membrane" else (None, None)
        dP = ufl.Measure("dP", domain=msh, subdomain_data=[
            (t, np.asarray(e, dtype=np.int32)) for t, e in self._vertex_entities],
            metadata=self.md)
        work, increments = 0, []
        for (kind, tag, a, b, mag), off in zip(self._terms, self.offsets, strict=True):
            dth = angle_increment(phasor(frame_gradient(r0, d), a, b),
                                  phasor(frame_gradient(rp, dp), a, b))
            if kind == "dP":
                meas = dP(tag)
                work += mag * (dth + off) * meas
            else:
                meas = ds(tag)
                length = self._length(ds, tag)
                work += (mag * dth + off / length) * meas
            increments.append(mag * dth * meas)
        return work, increments

    def _length(self, ds, tag):
        import dolfinx.fem as fem

        if tag not in self._edge_length:
            one = fem.Constant(self.space.mesh, 1.0)
            self._edge_length[tag] = self.space.mesh.comm.allreduce(
                fem.assemble_scalar(jit.form(one * ds(tag))))
        return self._edge_length[tag]

    def work(self, ds, dx):
        """UFL external work :math:`s(\\sum_k |M_k|\\theta_k + p V)` (``ds``: the model's
        facet measure carrying :attr:`facet_tags`, or None if there are none)."""
        import dolfinx.fem as fem

        work, increments = self._integrals(ds)
        self._increment_ufl = increments
        p = sum(self.pressures)
        if p != 0.0:
            self._pressure = fem.Constant(self.space.mesh, p)
            work += self._pressure * enclosed_volume(self.space.fields[0]) * dx
        return self.load_factor * work

    def accept(self) -> None:
        """After an accepted step: add each moment's rotation since the last accepted state
        to its offset and make the current state the last accepted one (``w_prev``)."""
        import dolfinx.fem as fem

        if not self.moments:
            return
        if self._increment_forms is None:
            self._increment_forms = [jit.form(f) for f in self._increment_ufl]
        self.space.prolong()
        comm = self.space.mesh.comm
        for (kind, _t, _a, _b, mag), f, off in zip(self._terms, self._increment_forms,
                                                   self.offsets, strict=True):
            inc = comm.allreduce(fem.assemble_scalar(f))
            off.value = float(off.value) + (inc / mag if kind == "dP" else inc)
        self.w_prev.x.array[:] = self.space.w.x.array

    def rotations(self) -> list[float]:
        """The unwrapped rotation of each moment's frame at the last accepted state [rad]
        (edge: its mean along the edge)."""
        out = []
        for (kind, tag, _a, _b, mag), off in zip(self._terms, self.offsets, strict=True):
            v = float(off.value)
            out.append(v if kind == "dP" else v / (mag * self._edge_length[tag]))
        return out


def _vertex_cell(msh, point) -> np.ndarray:
    """The (cell, local vertex) pair of one cell at the mesh vertex at ``point`` (empty on
    processes that do not own it): a vertex integral over it counts the vertex once."""
    import dolfinx.mesh as dmesh

    x = msh.geometry.x
    h = 1e-8 * float(np.ptp(x[:, :2], axis=0).max())
    verts = dmesh.locate_entities(
        msh, 0, lambda y: np.hypot(y[0] - point[0], y[1] - point[1]) < h)
    n_owned = msh.topology.index_map(0).size_local
    verts = verts[verts < n_owned]
    if not len(verts):
        return np.zeros(0, dtype=np.int32)
    tdim = msh.topology.dim
    msh.topology.create_connectivity(0, tdim)
    msh.topology.create_connectivity(tdim, 0)
    cell = int(msh.topology.connectivity(0, tdim).links(int(verts[0]))[0])
    local = int(np.flatnonzero(msh.topology.connectivity(tdim, 0).links(cell) == verts[0])[0])
    return np.array([cell, local], dtype=np.int32)
