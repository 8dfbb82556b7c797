"""Named blocks of a flat state vector.

A model integrates one flat array $y$ (see `_core/problem.py`), but reads it as blocks:
the rod as $y = [p, R, n, m]$, the concentric-tube models with per-tube blocks. A
[`StateLayout`][] names the blocks in order and gives each a static (Python int)
offset, so a model writes `ROD_STATE.get(y, "n")` where it would write `y[12:15]`, and
another model composes a layout by appending blocks to it (`extended`).

Every offset is a Python int: a block read is a static slice and compiles to exactly
what the literal slice did (no gather, no dynamic index), so the layout costs nothing
inside a vector field. A layout is plain static data (hashable, compared by value, not
a pytree): a module constant, a property built from a model's static structure, or an
`eqx.field(static=True)`.
"""

import math
import operator

import jax.numpy as jnp


class StateLayout:
    """Named, ordered blocks of a flat state vector, at static offsets.

    `StateLayout(p=3, R=9, n=3, m=3)`: the block sizes in order (non-negative Python
    ints; a block may be empty, e.g. a per-tube block of a one-tube robot).

    Blocks are read along the last axis, so a method taking a state `y` also takes a
    batch of states along leading axes (`solution.states`, shape (nodes, size)).
    Values are checked statically: a wrong name or a block of the wrong trailing size
    is a `ValueError` naming it, raised while the model is traced.

    **Example:**

    ```python
    ROD_STATE = StateLayout(p=3, R=9, n=3, m=3)
    R = ROD_STATE.get(y, "R", shape=(3, 3))
    dy = ROD_STATE.pack(p=dp, R=dR, n=dn, m=dm)
    y = ROD_STATE.add(y, n=-force, m=-moment)
    ```
    """

    __slots__ = ("_names", "_sizes", "_offsets", "_size")

    def __init__(self, **sizes: int):
        offsets = {}
        start = 0
        for name, size in sizes.items():
            try:
                size = operator.index(size)
            except TypeError:
                raise TypeError(
                    f"StateLayout: block {name!r} has size {size!r}: must be an int"
                ) from None
            if isinstance(size, bool) or size < 0:
                raise ValueError(
                    f"StateLayout: block {name!r} has size {size!r}: must be a "
                    "non-negative int"
                )
            offsets[name] = (start, size)
            start += size
        self._names = tuple(offsets)
        self._sizes = tuple(size for _, size in offsets.values())
        self._offsets = offsets
        self._size = start

    # --- structure -----------------------------------------------------------------------

    @property
    def size(self) -> int:
        """Length of the state vector (the sum of the block sizes)."""
        return self._size

    @property
    def names(self) -> tuple[str, ...]:
        """The block names, in order."""
        return self._names

    @property
    def sizes(self) -> tuple[int, ...]:
        """The block sizes, in the order of `names`."""
        return self._sizes

    def _block(self, name: str) -> tuple[int, int]:
        try:
            return self._offsets[name]
        except KeyError:
            raise ValueError(
                f"{self!r} has no block {name!r} (blocks: {', '.join(self._names)})"
            ) from None

    def offset(self, name: str) -> int:
        """Index of the first entry of block `name` (for one entry: `y[offset]`)."""
        return self._block(name)[0]

    def slice(self, name: str) -> slice:
        """The block `name` as a Python `slice` (for indexing along an axis other than
        the last, `tangents[:, layout.slice("R"), :]`, or a list of rows)."""
        start, size = self._block(name)
        return slice(start, start + size)

    def span(self, first: str, last: str) -> slice:
        """The blocks from `first` through `last` (in layout order), as one `slice`:
        `ROD_STATE.span("n", "m")` is the internal wrench $[n; m]$."""
        start, _ = self._block(first)
        end, size = self._block(last)
        if end < start:
            raise ValueError(f"{self!r}: block {last!r} comes before {first!r}")
        return slice(start, end + size)

    def extended(self, **sizes: int) -> "StateLayout":
        """This layout with more blocks appended: how a model composes another's state
        (the blocks of `self` keep their offsets, so `y[:self.size]` is a state of
        `self`)."""
        clash = [name for name in sizes if name in self._offsets]
        if clash:
            raise ValueError(
                f"{self!r} already has the blocks {', '.join(map(repr, clash))}"
            )
        return StateLayout(**dict(zip(self._names, self._sizes)), **sizes)

    # --- reading and writing states ----------------------------------------------------------

    def get(self, y, name: str, *, shape: tuple[int, ...] | None = None):
        """Block `name` of `y`: `y[..., slice]`, reshaped to `y.shape[:-1] + shape` if
        `shape` is given (`shape=(3, 3)` for a rotation stored row-major).

        `y` may also be a list of rows (the entries of one state, as a batch-last
        kernel `vector_field_rows` receives them): then the block's rows, as a list."""
        sl = self.slice(name)
        if isinstance(y, list | tuple):
            if shape is not None:
                raise ValueError(f"get({name!r}): a list of rows takes no shape")
            return y[sl]
        block = y[..., sl]
        if shape is None:
            return block
        shape = tuple(shape)
        if math.prod(shape) != sl.stop - sl.start:
            raise ValueError(
                f"get({name!r}, shape={shape}): block {name!r} has "
                f"{sl.stop - sl.start} entries"
            )
        return block.reshape(jnp.shape(y)[:-1] + shape)

    def pack(self, **blocks):
        """The state made of `blocks` (every block of the layout, by name, each of
        trailing size its block's, leading axes alike), concatenated in layout order
        along the last axis.

        Raises `ValueError` for a missing or unknown name, a block of the wrong trailing
        size, or blocks whose leading axes differ."""
        missing = [name for name in self._names if name not in blocks]
        unknown = [name for name in blocks if name not in self._offsets]
        if missing or unknown:
            parts = []
            if missing:
                parts.append(f"missing {', '.join(map(repr, missing))}")
            if unknown:
                parts.append(f"unknown {', '.join(map(repr, unknown))}")
            raise ValueError(f"{self!r}.pack: {'; '.join(parts)}")
        self._check_blocks(blocks, "pack")
        return jnp.concatenate([blocks[name] for name in self._names], axis=-1)

    def set(self, y, **blocks):
        """`y` with the named blocks set to the given values
        (`y.at[..., slice].set(value)`, in the order given)."""
        return self._scatter(y, blocks, "set")

    def add(self, y, **blocks):
        """`y` with the given values added to the named blocks
        (`y.at[..., slice].add(value)`, in the order given)."""
        return self._scatter(y, blocks, "add")

    def _scatter(self, y, blocks, what):
        """`y.at[..., slice].set` or `.add` of each block in turn (`what`)."""
        self._check_blocks(blocks, what, broadcast=True)
        for name, value in blocks.items():
            y = getattr(y.at[..., self.slice(name)], what)(value)
        return y

    def replace(self, y, **blocks):
        """`y` with the named blocks replaced, built by one concatenation of the new
        blocks and the runs of `y` between them (the form a fused kernel wants: on CPU a
        scatter, as `set` makes, does not fuse with its neighbours). The new blocks have
        `y`'s leading axes."""
        lead = self._check_blocks(blocks, "replace")
        if lead is not None and lead != tuple(jnp.shape(y)[:-1]):
            raise ValueError(
                f"{self!r}.replace: blocks have leading axes {lead}, the state "
                f"{tuple(jnp.shape(y)[:-1])}"
            )
        parts, run = [], None
        for name, (start, size) in self._offsets.items():
            if name in blocks:
                if run is not None and run < start:
                    parts.append(y[..., run:start])
                run = None
                parts.append(blocks[name])
            elif run is None:
                run = start
        if run is not None and run < self._size:
            parts.append(y[..., run : self._size])
        return jnp.concatenate(parts, axis=-1)

    def _check_blocks(self, blocks, what, *, broadcast=False):
        """The common leading axes of `blocks` (None if there are none), after checking
        names and trailing sizes (with `broadcast`, for `set` and `add`: a scalar, and
        leading axes that broadcast against the state's)."""
        lead = None
        for name, value in blocks.items():
            _, size = self._block(name)
            shape = tuple(jnp.shape(value))
            if broadcast and shape == ():
                continue
            if shape[-1:] != (size,):
                raise ValueError(
                    f"{self!r}.{what}: block {name!r} must have trailing size {size}, "
                    f"got shape {shape}"
                )
            if broadcast:
                continue
            if lead is None:
                lead = shape[:-1]
            elif shape[:-1] != lead:
                raise ValueError(
                    f"{self!r}.{what}: block {name!r} has leading axes {shape[:-1]}, "
                    f"others {lead}"
                )
        return lead

    # --- static data ------------------------------------------------------------------------

    def __contains__(self, name) -> bool:
        return name in self._offsets

    def __eq__(self, other) -> bool:
        if not isinstance(other, StateLayout):
            return NotImplemented
        return self._names == other._names and self._sizes == other._sizes

    def __hash__(self) -> int:
        return hash((StateLayout, self._names, self._sizes))

    def __repr__(self) -> str:
        blocks = ", ".join(f"{n}={s}" for n, s in zip(self._names, self._sizes))
        return f"StateLayout({blocks})"


__all__ = ["StateLayout"]
