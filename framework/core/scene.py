"""Scene: the rod network of a case (topology, DOF layout, masses, charges, start state).

Node 0 is the spider; thread j (0-based) owns nodes 1 + j N_t ... (j+1) N_t and
edges j N_t ... (j+1) N_t - 1; its first edge runs from the spider to its first
node (paper, Sec. II B). The DOF vector is
    xi = [x_0, x_1, ..., x_{n_t N_t}, theta^0, ..., theta^{n_t N_t - 1}]
so ndof = 3 (n_t N_t + 1) + n_t N_t (paper, Eq. 6).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gossamer.core.case import Case
from gossamer.core.errors import CaseError


@dataclass
class Scene:
    """Everything about a case that does not change during a run. SI units."""

    case: Case
    n_threads: int
    nodes_per_thread: int
    edge_nodes: np.ndarray        # (n_edges, 2) tail and head node of each edge
    edge_thread: np.ndarray       # (n_edges,) thread of each edge
    node_thread: np.ndarray       # (n_nodes,) thread of each node, -1 for the spider
    rest_length: np.ndarray       # (n_edges,) m
    voronoi_length: np.ndarray    # (n_nodes,) m: l/N inside, l/(2N) at tips, n_t l/(2N) at the spider
    bend_nodes: np.ndarray        # (n_bend, 3) node triples at internal thread nodes
    bend_edges: np.ndarray        # (n_bend, 2) edge before and after
    tip_nodes: np.ndarray         # (n_threads,)
    mass: np.ndarray              # (ndof,) lumped mass (kg) or rotational inertia (kg m^2)
    charge: np.ndarray            # (n_nodes,) C; charge[0] is the spider's Q_s
    q0: np.ndarray                # (ndof,) start configuration
    fixed: np.ndarray             # (ndof,) bool, DOFs held at their start value
    field_model: object = None    # FieldModel or None
    reference_force: float = 1.0  # N, scale of the residual (spider weight by default)
    reference_length: float = 1.0  # m, thread length
    notes: list[str] = field(default_factory=list)

    @property
    def n_nodes(self) -> int:
        return self.n_threads * self.nodes_per_thread + 1

    @property
    def n_edges(self) -> int:
        return self.n_threads * self.nodes_per_thread

    @property
    def ndof(self) -> int:
        return 3 * self.n_nodes + self.n_edges

    @property
    def case_source(self) -> str:
        return self.case.source

    def node_dofs(self, nodes) -> np.ndarray:
        """DOF indices (k, 3) of the positions of ``nodes``."""
        nodes = np.asarray(nodes, dtype=np.int64)
        if nodes.size and (nodes.min() < 0 or nodes.max() >= self.n_nodes):
            raise IndexError(f"node indices must lie in [0, {self.n_nodes}); got {nodes.min()}..{nodes.max()}")
        return 3 * nodes[..., None] + np.arange(3)

    def twist_dofs(self, edges) -> np.ndarray:
        """DOF indices of the twist angles of ``edges``."""
        edges = np.asarray(edges, dtype=np.int64)
        if edges.size and (edges.min() < 0 or edges.max() >= self.n_edges):
            raise IndexError(f"edge indices must lie in [0, {self.n_edges}); got {edges.min()}..{edges.max()}")
        return 3 * self.n_nodes + edges

    def positions(self, q: np.ndarray) -> np.ndarray:
        """View (n_nodes, 3) of the node positions in ``q``."""
        return q[: 3 * self.n_nodes].reshape(-1, 3)

    def thetas(self, q: np.ndarray) -> np.ndarray:
        return q[3 * self.n_nodes:]

    @property
    def position_dof(self) -> np.ndarray:
        """Mask of the position DOFs (as opposed to twist angles)."""
        mask = np.zeros(self.ndof, dtype=bool)
        mask[: 3 * self.n_nodes] = True
        return mask

    @property
    def charged_nodes(self) -> np.ndarray:
        return np.flatnonzero(self.charge != 0.0)

    def thread_nodes(self, thread: int) -> np.ndarray:
        """Nodes of one thread from the spider outwards, spider included."""
        first = 1 + thread * self.nodes_per_thread
        return np.concatenate(([0], np.arange(first, first + self.nodes_per_thread)))


def thread_frames(count: int, direction: np.ndarray) -> np.ndarray:
    """Each thread's start frame (count, 3, 3): columns radial, tangential and along ``direction``.

    Thread t sits at angle 2 pi t / count on the polygon of :func:`thread_layout`.
    """
    d = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    angle = 2.0 * np.pi * np.arange(count) / count
    radial = np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * w
    tangential = -np.sin(angle)[:, None] * u + np.cos(angle)[:, None] * w
    return np.stack([radial, tangential, np.broadcast_to(d, radial.shape)], axis=2)


def thread_layout(count: int, spacing: float, direction: np.ndarray) -> np.ndarray:
    """Horizontal offsets (count, 3) of the threads: a regular polygon of side ``spacing``."""
    if count == 1:
        return np.zeros((1, 3))
    radius = spacing / (2.0 * np.sin(np.pi / count))
    return radius * thread_frames(count, direction)[:, :, 0]


def node_charges(case: Case, n_threads: int, n_per: int, voronoi: np.ndarray) -> np.ndarray:
    """Charges per node (C) from ``[charge]`` and ``[spider] charge`` (paper, Sec. II B).

    Each thread carries Q_t/n_t. tip: all of it on the tip node. uniform: the
    line density Q_t/(n_t l_t), each node the charge of its Voronoi cell (dl
    inside, dl/2 at the tip, and the threads' half edges next to the spider on
    node 0, which carries Q_s besides), so the answers converge in N_t.
    equal: the paper's literal q_i = (Q_t/n_t) dl/l_t, the same on all N_t
    thread nodes, which puts an extra Q_t/(2 n_t N_t) at the tip and does not
    converge in N_t.
    """
    charge = np.zeros(n_threads * n_per + 1)
    if not case.has("charge"):
        return charge
    charge[0] = case["spider"]["charge"]
    per_thread = case["charge"]["total"] / n_threads
    nodes = 1 + np.arange(n_threads * n_per)
    local = (nodes - 1) % n_per
    mode = case["charge"]["distribution"]
    if mode == "tip":
        charge[nodes[local == n_per - 1]] = per_thread
    elif mode == "equal":
        charge[nodes] = per_thread / n_per
    else:
        density = per_thread / case["threads"]["length"]     # C/m
        charge[nodes] = density * voronoi[nodes]
        charge[0] += density * voronoi[0]
    return charge


def build_scene(case: Case, field_model=None) -> Scene:
    """Topology, DOF layout, masses, charges and the straight start state of a case."""
    th = case["threads"]
    n_t, n_per, length = th["count"], th["nodes"], th["length"]
    n_nodes, n_edges = n_t * n_per + 1, n_t * n_per
    dl = length / n_per

    nodes = np.arange(1, n_nodes)
    local = (nodes - 1) % n_per
    tails = np.where(local == 0, 0, nodes - 1)
    edge_nodes = np.stack([tails, nodes], axis=1)
    edge_thread = (nodes - 1) // n_per
    node_thread = np.concatenate(([-1], edge_thread))

    # Bending/twisting stencils at each internal node: a thread's first node to its last but one.
    inner_edges = np.flatnonzero(local < n_per - 1)
    bend_edges = np.stack([inner_edges, inner_edges + 1], axis=1)
    bend_nodes = np.stack([edge_nodes[inner_edges, 0], edge_nodes[inner_edges, 1],
                           edge_nodes[inner_edges + 1, 1]], axis=1)
    tip_nodes = nodes[local == n_per - 1]

    direction = np.asarray(th["direction"], dtype=float)
    direction /= np.linalg.norm(direction)
    offsets = thread_layout(n_t, th["spacing"], direction)
    radius = np.linalg.norm(offsets[0])
    if radius >= dl:
        raise CaseError(case.source, "threads.spacing",
                        f"threads {th['spacing']:g} m apart do not fit below the first edge ({dl:g} m long)",
                        "use a smaller spacing, fewer threads or fewer nodes")
    # The first edge rises from the spider to the thread's vertical line with length dl.
    rise = np.sqrt(dl * dl - radius * radius) + dl * np.arange(n_per)
    spider = np.asarray(case["spider"]["position"], dtype=float)
    x = np.empty((n_nodes, 3))
    x[0] = spider
    x[1:] = (spider + offsets[:, None, :] + rise[None, :, None] * direction).reshape(-1, 3)

    rest = np.linalg.norm(x[edge_nodes[:, 1]] - x[edge_nodes[:, 0]], axis=1)
    voronoi = np.full(n_nodes, dl)
    voronoi[tip_nodes] = 0.5 * dl
    voronoi[0] = 0.5 * dl * n_t

    area = np.pi * th["radius"] ** 2
    edge_mass = th["density"] * area * rest
    ndof = 3 * n_nodes + n_edges
    mass = np.empty(ndof)
    node_mass = np.empty(n_nodes)
    node_mass[0] = case["spider"]["mass"]
    node_mass[1:] = edge_mass  # paper: rho pi r^2 dl on each thread node
    mass[: 3 * n_nodes] = np.repeat(node_mass, 3)
    mass[3 * n_nodes:] = 0.5 * edge_mass * th["radius"] ** 2

    q0 = np.zeros(ndof)
    q0[: 3 * n_nodes] = x.ravel()

    fixed = np.zeros(ndof, dtype=bool)
    cons = case["constraints"]
    for node in cons["fixed_nodes"]:
        fixed[3 * node: 3 * node + 3] = True
    fixed[3 * n_nodes + np.asarray(cons["fixed_twist"], dtype=np.int64)] = True

    g = case["gravity"]["g"]
    free_mass = mass[: 3 * n_nodes][~fixed[: 3 * n_nodes]].sum() / 3.0
    reference_force = case["solver"].get("reference_force", 0.0) or g * free_mass
    if reference_force <= 0.0:
        reference_force = 1.0e-6

    return Scene(
        case=case, n_threads=n_t, nodes_per_thread=n_per, edge_nodes=edge_nodes,
        edge_thread=edge_thread, node_thread=node_thread, rest_length=rest,
        voronoi_length=voronoi, bend_nodes=bend_nodes, bend_edges=bend_edges,
        tip_nodes=tip_nodes, mass=mass, charge=node_charges(case, n_t, n_per, voronoi),
        q0=q0, fixed=fixed, field_model=field_model, reference_force=reference_force,
        reference_length=length,
    )
