"""The memory plan of a solve: what each phase may allocate, decided before it allocates.

A :class:`MemoryPlan` holds the **limit** [bytes] the whole process may hold: by default
:data:`MEMORY_FRACTION` of the machine's memory (``MemTotal``, bounded by a cgroup
``memory.max``), or less when less is available as the solve starts (the process's own resident
memory plus the system's ``MemAvailable``: at most :data:`BUSY_SHARE` of it) -- a fixed number
on a given machine unless it is busy, so the phases sized from it, and the solution, do not
change from run to run with the other processes' memory -- or what the user asked (``usdgonio
solve --memory-limit GB``). An address-space limit (``ulimit -v``, ``prlimit --as``,
``resource.RLIMIT_AS``) bounds it too: there an allocation fails with a
``MemoryError`` instead of the kernel killing the process, so the plan keeps
:data:`AS_FRACTION` of the free address space as headroom.

Before a phase allocates, it asks :meth:`MemoryPlan.headroom` (bytes it may still add now) and
sizes itself from its inputs with the per-item costs below (measured on this project's scenes:
``bench/memory``). A phase that would not fit *degrades* (fewer texels, fewer links, smaller
ray batches) and records it with :meth:`MemoryPlan.degrade`, which the solve's summary lists; when
no degradation fits, :meth:`MemoryPlan.require` raises :class:`MemoryBudgetError`, whose message
is one line naming the phase, the need and the limit.

The plan in force is process-wide context (:func:`using`, :func:`active`), so a deep loop (a
batch of shadow rays) can size itself without every caller passing the plan down:
:func:`ray_batch` is :data:`RAY_BATCH` rays, or fewer when the headroom is small.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import resource
from dataclasses import dataclass, field

__all__ = ["MemoryPlan", "MemoryBudgetError", "using", "active", "ray_batch", "gb",
           "memory_available_bytes", "memory_total_bytes", "resident_bytes", "trim", "jit_state",
           "MEMORY_FRACTION", "BUSY_SHARE", "RAY_BATCH", "RAY_BATCH_REPORTED",
           "BYTES_PER_RAY", "BYTES_PER_LINK", "BYTES_PER_LINK_BASE",
           "BYTES_PER_TW_ENTRY", "BYTES_PER_OCCLUDER_TRIANGLE", "LINK_SHARE"]

#: Share of the machine's memory a solve plans to use by default.
MEMORY_FRACTION = 0.5
#: ... at most this share of what is available when the solve starts (a busy machine).
BUSY_SHARE = 0.8
#: Share of the free address space (under an address-space limit) a phase may plan to use: the
#: estimates are approximate and allocators fragment.
AS_FRACTION = 0.7
#: Largest shadow-ray batch [rays] any loop casts at once.
RAY_BATCH = 1 << 20
#: Smallest batch a loop is ever cut to (below it the batch overhead dominates).
MIN_RAY_BATCH = 1 << 12
#: A batch cut to this many rays or fewer is listed among the solve's degradations; a smaller cut
#: is not (the rays and the results are the same to the bit, and a few more calls cost nothing
#: measurable: the Teapot's 1 010 041-ray batches under an 8 GB address-space cap were reported).
RAY_BATCH_REPORTED = RAY_BATCH // 2
#: Peak working memory per shadow ray of a link-visibility batch [bytes]: the (L, s, 3) float64
#: endpoints and normals, kernel weights, and the ray caster's float32 copies and offsets.
BYTES_PER_RAY = 600
#: Peak working memory per link of the hierarchical solve [bytes] (the link arrays, their
#: transport matrices and transposes, the error estimate's temporaries), measured ~850 B on the
#: Slater room and the Teapot; rounded up.
BYTES_PER_LINK = 1000
#: When the links are known (before they are evaluated: ``hr.links.link_bytes``), their peak
#: working memory is counted in two parts [bytes]: per link without its transport weights, and
#: per transport-weight entry of a cluster link (one per occupied normal bin of each descendant
#: it is evaluated over, ``hr.links.CLUSTER_DEPTH`` levels down; float64 value and int32
#: column, in the evaluated chunks and their stack at once). ``bench/assets`` dirty_1e6's
#: first round: 1.06 M initial links, 17.4 entries each (its curved props occupy many bins),
#: 946 B per link measured above the resident memory before them, 978 B planned; with
#: :data:`BYTES_PER_LINK` the Slater room and the Teapot (a few entries per link) stay near
#: their measured ~850 B.
BYTES_PER_LINK_BASE = 700
BYTES_PER_TW_ENTRY = 16
#: Share of the memory headroom the links may take (the rest: elements, gather, temporaries).
LINK_SHARE = 0.6
#: Resident memory of the ray caster's scene per triangle [bytes] (Embree's BVH and vertex
#: copies, :class:`radiosity.visibility.Occluders`): ~180 B measured at 10^6 triangles; rounded up.
BYTES_PER_OCCLUDER_TRIANGLE = 200
#: Share of the headroom a ray batch may take (the rest holds the phase's own data).
RAY_SHARE = 0.25


def gb(n_bytes: float) -> str:
    """``n_bytes`` as a short GB figure (``'1.23 GB'``)."""
    return f"{n_bytes / 1e9:.3g} GB"


class MemoryBudgetError(MemoryError):
    """A phase whose smallest form does not fit the memory limit.

    ``str(err)`` is one line: ``"<phase>: needs about <X> GB (<what>), over the memory limit of
    <Y> GB (<why the limit>)<; hint>"``.
    """

    def __init__(self, phase: str, need: float, limit: float, what: str, source: str,
                 hint: str = ""):
        self.phase, self.need, self.limit = phase, float(need), float(limit)
        text = (f"{phase}: needs about {gb(need)} ({what}), over the memory limit of {gb(limit)} "
                f"({source})")
        super().__init__(text + (f"; {hint}" if hint else ""))


def _meminfo(key: str) -> int | None:
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup(key: str) -> int | None:
    """This process's cgroup v2 ``memory.<key>`` [bytes], or None (unknown or "max")."""
    try:
        with open("/proc/self/cgroup", encoding="ascii") as handle:
            rel = handle.read().strip().split("\n")[0].split(":", 2)[2]
        base = os.path.join("/sys/fs/cgroup", rel.lstrip("/"))
        with open(os.path.join(base, f"memory.{key}"), encoding="ascii") as handle:
            value = handle.read().strip()
        return None if value == "max" else int(value)
    except (OSError, ValueError, IndexError):
        return None


def _cgroup_free() -> int | None:
    """Bytes left under the cgroup v2 ``memory.max`` of this process, or None (no limit)."""
    cap = _cgroup("max")
    if cap is None:
        return None
    used = _cgroup("current")
    return None if used is None else max(0, cap - used)


def memory_total_bytes() -> int | None:
    """The machine's memory [bytes] (``MemTotal``), bounded by a cgroup ``memory.max``."""
    total, cap = _meminfo("MemTotal"), _cgroup("max")
    if cap is not None:
        total = cap if total is None else min(total, cap)
    return total


def memory_available_bytes() -> int | None:
    """Memory the system can still give this process [bytes]: ``MemAvailable``, bounded by a
    cgroup limit; None when unknown."""
    free = _meminfo("MemAvailable")
    if free is None:
        try:
            free = int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            free = None
    cg = _cgroup_free()
    if cg is not None:
        free = cg if free is None else min(free, cg)
    return free


def _statm() -> tuple[int, int]:
    """(virtual size, resident size) of this process [bytes]."""
    page = os.sysconf("SC_PAGE_SIZE")
    try:
        with open("/proc/self/statm", encoding="ascii") as handle:
            size, rss = handle.read().split()[:2]
        return int(size) * page, int(rss) * page
    except (OSError, ValueError):
        return 0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def peak_resident_bytes() -> int:
    """Peak resident memory of this process [bytes]: ``VmHWM`` of /proc/self/status.

    ``getrusage().ru_maxrss`` is only the fallback: on Linux it keeps the high-water mark of the
    process image before ``exec``, so a solve started from a large parent (a test runner, a
    batch worker) would report the parent's size as its own peak.
    """
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def trim() -> None:
    """Give the heap's free pages back to the system (glibc ``malloc_trim``; nothing elsewhere).
    A phase's freed temporaries otherwise stay resident: after the solver-mesh build of
    ``bench/assets`` dirty_1e6, 300 of its 500 MB, which the plan would count as held."""
    global _LIBC
    if _LIBC is None:
        try:
            import ctypes

            _LIBC = ctypes.CDLL("libc.so.6")
            _LIBC.malloc_trim.argtypes = [ctypes.c_size_t]
        except (OSError, AttributeError):
            _LIBC = False
    if _LIBC:
        _LIBC.malloc_trim(0)


_LIBC = None


def resident_bytes() -> int:
    """Resident memory of this process now [bytes]."""
    return _statm()[1]


def jit_state(module) -> str:
    """What the first call of ``module``'s numba dispatchers (``cache=True``) will cost this
    process: ``"loaded"`` (one already ran here: nothing more), ``"cached"`` (compiled code on
    disk for the current source: it is loaded) or ``"cold"`` (no such code, or a source newer
    than it: LLVM compiles, a transient several times the size of the code it leaves).

    Read from numba's on-disk cache index (stale entries are dropped by numba itself); when that
    cannot be read (another numba, no cache), ``"cold"``: the conservative answer.
    """
    dispatchers = [d for d in vars(module).values() if hasattr(d, "signatures")
                   and hasattr(d, "py_func")]
    if any(d.signatures for d in dispatchers):
        return "loaded"
    try:
        if any(d._cache._cache_file._load_index() for d in dispatchers):
            return "cached"
    except Exception:  # noqa: BLE001 - numba internals; unknown means plan for the compile
        pass
    return "cold"


def _address_space_free() -> int | None:
    """Bytes of address space left under ``RLIMIT_AS``, or None when unlimited."""
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    return max(0, int(soft) - _statm()[0])


@dataclass
class MemoryPlan:
    """The memory limit of one solve and what was degraded to keep under it.

    limit : bytes the process may hold (resident) during the solve.
    source : why that limit (``"--memory-limit 2"``, ``"half of the 21.5 GB available"``).
    degraded : one line per degradation, ``"<phase>: <what changed> (<why>)"``.
    """

    limit: float
    source: str
    degraded: list[str] = field(default_factory=list)
    _keys: dict = field(default_factory=dict, repr=False)
    _ray_min: float = field(default=float("inf"), repr=False)

    @classmethod
    def default(cls, limit_gb: float | None = None, source: str | None = None) -> "MemoryPlan":
        """The plan for a solve starting now: ``limit_gb`` [GB] when given (> 0; ``source`` says
        where it comes from, default ``--memory-limit``), else :data:`MEMORY_FRACTION` of the
        machine's memory, at most :data:`BUSY_SHARE` of what is available (this process's
        resident memory plus ``MemAvailable``; module doc)."""
        if limit_gb is not None:
            if not (limit_gb > 0) or limit_gb != limit_gb or limit_gb == float("inf"):
                raise ValueError(f"memory limit must be a positive number of GB, got {limit_gb!r}")
            return cls(float(limit_gb) * 1e9, source or f"--memory-limit {limit_gb:g}")
        free = memory_available_bytes()
        if free is None:
            return cls(float("inf"), "memory available unknown")
        available = resident_bytes() + free
        total = memory_total_bytes()
        if total is None:
            return cls(MEMORY_FRACTION * available,
                       f"{MEMORY_FRACTION:g} of the {gb(available)} available")
        if MEMORY_FRACTION * total <= BUSY_SHARE * available:
            return cls(MEMORY_FRACTION * total, f"{MEMORY_FRACTION:g} of the {gb(total)} memory")
        return cls(BUSY_SHARE * available,
                   f"{BUSY_SHARE:g} of the {gb(available)} available (of {gb(total)})")

    def limit_now(self) -> tuple[float, float, str]:
        """(headroom, the limit it is under, why that limit) [bytes]."""
        used = resident_bytes()
        room, limit, why = self.limit - used, self.limit, self.source
        af = _address_space_free()
        if af is not None and AS_FRACTION * af < room:
            room, why = AS_FRACTION * af, "the process's address-space limit"
            limit = used + room
        return max(0.0, float(room)), float(limit), why

    def headroom(self) -> float:
        """Bytes a phase may still allocate now: the limit less what is resident, and at most
        :data:`AS_FRACTION` of the free address space under an address-space limit."""
        return self.limit_now()[0]

    def require(self, phase: str, need: float, what: str, hint: str = "") -> None:
        """Raise :class:`MemoryBudgetError` when ``need`` more bytes do not fit the headroom
        (the message's need counts what is already resident)."""
        room, limit, why = self.limit_now()
        if need > room:
            raise MemoryBudgetError(phase, resident_bytes() + need, limit, what, why, hint)

    def fit(self, count: int, bytes_each: float, share: float = 1.0,
            reserved: float = 0.0) -> int:
        """How many items of ``bytes_each`` fit ``share`` of the headroom (``count`` at most),
        ``reserved`` bytes of it being promised to what is not allocated yet."""
        room = share * max(0.0, self.headroom() - reserved)
        return int(min(count, room // max(bytes_each, 1.0)))

    def degrade(self, phase: str, text: str, key: str | None = None) -> None:
        """Record a degradation ``"<phase>: <text>"``, listed once in the solve's summary; a
        later one with the same ``key`` replaces it (a ray batch cut again, further)."""
        line = f"{phase}: {text}"
        key = key or line
        if key in self._keys:
            self.degraded[self._keys[key]] = line
        else:
            self._keys[key] = len(self.degraded)
            self.degraded.append(line)

    def as_report(self) -> dict:
        """``{"limit_gb", "source", "degraded"}`` for a solve's summary (limit None if unknown)."""
        lim = self.limit if self.limit != float("inf") else None
        return {"limit_gb": None if lim is None else round(lim / 1e9, 3), "source": self.source,
                "degraded": list(self.degraded)}

    def ray_batch(self, bytes_per_ray: float = BYTES_PER_RAY) -> int:
        """Rays a loop may cast at once: :data:`RAY_BATCH`, fewer when :data:`RAY_SHARE` of the
        headroom holds less (never below :data:`MIN_RAY_BATCH`); a cut to
        :data:`RAY_BATCH_REPORTED` or fewer is recorded as a degradation."""
        n = max(self.fit(RAY_BATCH, bytes_per_ray, RAY_SHARE), MIN_RAY_BATCH)
        if n <= RAY_BATCH_REPORTED and n < self._ray_min:
            self._ray_min = n
            _, limit, why = self.limit_now()    # the limit that binds, e.g. an address-space one
            self.degrade("rays", f"shadow-ray batches cut to {n} rays or fewer from "
                                 f"{RAY_BATCH} (memory limit {gb(limit)}, {why})", key="rays")
        return n


_ACTIVE: contextvars.ContextVar[MemoryPlan | None] = contextvars.ContextVar("memory_plan",
                                                                             default=None)


def active() -> MemoryPlan | None:
    """The plan in force (:func:`using`), or None."""
    return _ACTIVE.get()


@contextlib.contextmanager
def using(plan: MemoryPlan | None):
    """Put ``plan`` in force for the ``with`` block (nested plans restore the outer one)."""
    token = _ACTIVE.set(plan)
    try:
        yield plan
    finally:
        _ACTIVE.reset(token)


def ray_batch(bytes_per_ray: float = BYTES_PER_RAY) -> int:
    """Shadow rays a loop may cast at once under the plan in force (:data:`RAY_BATCH` without
    one)."""
    plan = active()
    return RAY_BATCH if plan is None else plan.ray_batch(bytes_per_ray)
