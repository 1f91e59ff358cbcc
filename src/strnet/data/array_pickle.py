"""Read a pickle of plain containers and NumPy arrays without unpickling it (`traj_data.pkl`).

`pickle.Unpickler`, even restricted to NumPy's reconstruction globals, hands the file's bytes to
NumPy's C code (`ndarray.__setstate__`, `dtype.__setstate__`, `scalar`), and a corrupted byte there
can crash the process (SIGSEGV) or raise OverflowError / MemoryError / SystemError. This module
instead interprets the pickle opcodes in Python (`pickletools.genops`) and builds only what a GNM
trajectory file holds: dicts, lists, tuples, strings, numbers and arrays of a fixed set of plain
dtypes. An array is made by `np.frombuffer` only after its dtype, shape and byte count agree, so no
untrusted value reaches native code. Anything else (other globals, persistent ids, extension codes,
out-of-band buffers, instances) is refused. Every failure is a `ValueError` naming the file.

Protocols 0-5 are read, including protocol 2's `_codecs.encode(text, "latin1")` and `bytes()` for
bytes and protocol 5's `_frombuffer`, and object-dtype arrays of numbers (older GNM releases).
"""

from __future__ import annotations

import io
import math
import pickletools

import numpy as np

# Array dtypes a trajectory file may hold: (kind and size as NumPy pickles them) -> NumPy type code.
_DTYPE_CODES = {
    "b1": "?", "i1": "i1", "i2": "i2", "i4": "i4", "i8": "i8", "u1": "u1", "u2": "u2", "u4": "u4", "u8": "u8",
    "f2": "f2", "f4": "f4", "f8": "f8", "c8": "c8", "c16": "c16", "O8": "O", "O4": "O",
}
_ENDIANS = {"<", ">", "|", "="}
_MAX_DIMS = 32
_NUMPY_MODULES = ("numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric", "numpy._core.numeric", "numpy")
_GLOBALS = {
    ("numpy", "ndarray"): "ndarray",
    ("numpy", "dtype"): "dtype",
    ("numpy.core.multiarray", "_reconstruct"): "reconstruct",
    ("numpy._core.multiarray", "_reconstruct"): "reconstruct",
    ("numpy.core.multiarray", "scalar"): "scalar",
    ("numpy._core.multiarray", "scalar"): "scalar",
    ("numpy.core.numeric", "_frombuffer"): "frombuffer",
    ("numpy._core.numeric", "_frombuffer"): "frombuffer",
    ("_codecs", "encode"): "encode",
    ("__builtin__", "bytes"): "bytes",  # protocol 2's b"" (an empty array's data)
    ("builtins", "bytes"): "bytes",
}
_PLAIN = (int, float, complex, bool, type(None))


class PickleRefused(ValueError):
    """The file is not a pickle of plain containers and arrays (or is corrupt)."""


class _Global:
    def __init__(self, role: str) -> None:
        self.role = role


class _Dtype:
    """A dtype being rebuilt: `numpy.dtype(code, ...)` then BUILD with the byte order."""

    def __init__(self, code: str) -> None:
        if code not in _DTYPE_CODES:
            raise PickleRefused(f"array dtype {code!r} is not allowed (expected one of {sorted(_DTYPE_CODES)})")
        self.code = code
        self.endian = "="

    def build(self, state: object) -> None:
        if not isinstance(state, tuple) or len(state) < 2 or state[1] not in _ENDIANS:
            raise PickleRefused("malformed dtype state")
        self.endian = state[1]

    def resolve(self) -> np.dtype:
        code = _DTYPE_CODES[self.code]
        if code in ("O", "?", "i1", "u1"):
            return np.dtype(code)
        return np.dtype((self.endian if self.endian != "|" else "=") + code)


class _Array:
    """An array made by `_reconstruct(ndarray, ...)`, completed by BUILD with its state."""


def _as_dtype(value: object) -> np.dtype:
    if not isinstance(value, _Dtype):
        raise PickleRefused(f"expected an array dtype, found {type(value).__name__}")
    return value.resolve()


def _shape(value: object) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        value = (value,)
    if not isinstance(value, tuple) or len(value) > _MAX_DIMS or not all(isinstance(v, int) and v >= 0 for v in value):
        raise PickleRefused(f"malformed array shape (expected a tuple of at most {_MAX_DIMS} non-negative integers)")
    return tuple(int(v) for v in value)


def _make_array(shape_value: object, dtype_value: object, fortran: object, data: object) -> np.ndarray:
    """The array of `shape` and `dtype` from `data`; only once every size agrees."""
    shape, dtype = _shape(shape_value), _as_dtype(dtype_value)
    count = math.prod(shape)
    order = "F" if fortran is True or fortran == "F" else "C"
    if dtype == np.dtype(object):
        if not isinstance(data, list) or len(data) != count or not all(isinstance(v, _PLAIN) for v in data):
            raise PickleRefused(f"object array of shape {shape} needs a list of {count} numbers")
        array = np.empty(count, dtype=object)
        array[:] = data
        return array.reshape(shape, order=order)
    if isinstance(data, str):
        data = data.encode("latin1")  # protocol 0-2 text of a Python 2 `str`
    if not isinstance(data, (bytes, bytearray)):
        raise PickleRefused(f"array data must be bytes, found {type(data).__name__}")
    if count * dtype.itemsize != len(data):
        raise PickleRefused(f"array of shape {shape} and dtype {dtype} needs {count * dtype.itemsize} bytes, found {len(data)}")
    return np.frombuffer(bytes(data), dtype=dtype).reshape(shape, order=order).copy()


def _call(func: object, args: object) -> object:
    """REDUCE: call one of the allowed globals with checked arguments."""
    if not isinstance(func, _Global):
        raise PickleRefused(f"refusing to call a {type(func).__name__} (only NumPy array reconstruction is allowed)")
    if not isinstance(args, tuple):
        raise PickleRefused("malformed call arguments")
    if func.role == "dtype":
        if not args or not isinstance(args[0], str):
            raise PickleRefused("malformed dtype arguments")
        return _Dtype(args[0])
    if func.role == "reconstruct":
        if len(args) != 3 or not isinstance(args[0], _Global) or args[0].role != "ndarray":
            raise PickleRefused("_reconstruct may only build a numpy.ndarray")
        return _Array()
    if func.role == "scalar":
        if len(args) != 2:
            raise PickleRefused("malformed scalar arguments")
        dtype = _as_dtype(args[0])
        if dtype == np.dtype(object):
            if not isinstance(args[1], _PLAIN):
                raise PickleRefused("an object scalar must be a number")
            return args[1]
        data = args[1].encode("latin1") if isinstance(args[1], str) else args[1]
        if not isinstance(data, (bytes, bytearray)) or len(data) != dtype.itemsize:
            raise PickleRefused(f"a {dtype} scalar needs {dtype.itemsize} bytes")
        return np.frombuffer(bytes(data), dtype=dtype)[0]
    if func.role == "frombuffer":
        if len(args) != 4:
            raise PickleRefused("malformed _frombuffer arguments")
        return _make_array(args[2], args[1], args[3], args[0])
    if func.role == "encode":
        if len(args) != 2 or not isinstance(args[0], str) or args[1] not in ("latin1", "latin-1"):
            raise PickleRefused("_codecs.encode may only turn text into latin1 bytes")
        return args[0].encode("latin1")
    if func.role == "bytes":
        if args:
            raise PickleRefused("bytes() may only make the empty bytes")
        return b""
    raise PickleRefused(f"refusing to call {func.role}")


def _build(obj: object, state: object) -> object:
    """BUILD: complete a dtype (byte order) or an array (shape, dtype, order, data)."""
    if isinstance(obj, _Dtype):
        obj.build(state)
        return obj
    if isinstance(obj, _Array):
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise PickleRefused("malformed array state")
        return _make_array(*state[-4:])
    raise PickleRefused(f"refusing to set the state of a {type(obj).__name__}")


def _pop_mark(stack: list, marks: list) -> list:
    if not marks:
        raise PickleRefused("MARK missing")
    items = stack[marks[-1]:]
    del stack[marks.pop():]
    return items


def _check_complete(root: object) -> None:
    """Refuse arrays left without their state anywhere in the result (walked without recursion)."""
    seen, todo = set(), [root]
    while todo:
        item = todo.pop()
        if isinstance(item, (_Array, _Dtype, _Global)):
            raise PickleRefused(f"incomplete pickle: a {type(item).__name__.strip('_').lower()} is left over")
        if isinstance(item, (list, tuple, dict, set, frozenset)) and id(item) not in seen:
            seen.add(id(item))
            todo.extend(item.values() if isinstance(item, dict) else item)
            if isinstance(item, dict):
                todo.extend(item.keys())


def _interpret(data: bytes) -> object:
    stack: list = []
    marks: list[int] = []
    memo: dict[int, object] = {}

    def pop():
        if len(stack) <= (marks[-1] if marks else 0):
            raise PickleRefused("stack underflow")
        return stack.pop()

    for opcode, arg, _pos in pickletools.genops(io.BytesIO(data)):
        name = opcode.name
        if name in ("PROTO", "FRAME"):
            continue
        if name == "STOP":
            if len(stack) != 1 or marks:
                raise PickleRefused("malformed pickle end")
            _check_complete(stack[0])
            return stack[0]
        if name == "MARK":
            marks.append(len(stack))
        elif name == "POP":
            pop()
        elif name == "POP_MARK":
            _pop_mark(stack, marks)
        elif name == "DUP":
            stack.append(pop())
            stack.append(stack[-1])
        # ---- values
        elif name in ("INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT",
                      "UNICODE", "SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8",
                      "SHORT_BINBYTES", "BINBYTES", "BINBYTES8", "BYTEARRAY8"):
            stack.append(arg)
        elif name in ("STRING", "BINSTRING", "SHORT_BINSTRING"):
            # Python 2 `str`: text when it is ASCII, else bytes (NumPy data, handled in _make_array)
            stack.append(arg.decode("ascii") if isinstance(arg, bytes) and arg.isascii() else arg)
        elif name == "NONE":
            stack.append(None)
        elif name in ("NEWTRUE", "NEWFALSE"):
            stack.append(name == "NEWTRUE")
        # ---- containers
        elif name in ("EMPTY_DICT", "DICT"):
            items = _pop_mark(stack, marks) if name == "DICT" else []
            if len(items) % 2:
                raise PickleRefused("odd number of dict items")
            stack.append(dict(zip(items[::2], items[1::2])))
        elif name in ("EMPTY_LIST", "LIST"):
            stack.append(_pop_mark(stack, marks) if name == "LIST" else [])
        elif name in ("EMPTY_TUPLE", "TUPLE"):
            stack.append(tuple(_pop_mark(stack, marks)) if name == "TUPLE" else ())
        elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
            size = int(name[-1])
            items = [pop() for _ in range(size)][::-1]
            stack.append(tuple(items))
        elif name in ("EMPTY_SET", "FROZENSET"):
            stack.append(frozenset(_pop_mark(stack, marks)) if name == "FROZENSET" else set())
        elif name in ("APPEND", "APPENDS", "ADDITEMS", "SETITEM", "SETITEMS"):
            items = [pop()] if name == "APPEND" else _pop_mark(stack, marks) if name.endswith("S") else None
            if name == "SETITEM":
                value = pop()
                items = [pop(), value]
            target = pop()
            if name.startswith("APPEND") and isinstance(target, list):
                target.extend(items)
            elif name == "ADDITEMS" and isinstance(target, set):
                target.update(items)
            elif name.startswith("SETITEM") and isinstance(target, dict) and len(items) % 2 == 0:
                target.update(zip(items[::2], items[1::2]))
            else:
                raise PickleRefused(f"{name} on a {type(target).__name__}")
            stack.append(target)
        # ---- memo
        elif name in ("PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"):
            if not stack:
                raise PickleRefused("memoising an empty stack")
            memo[len(memo) if name == "MEMOIZE" else arg] = stack[-1]
        elif name in ("GET", "BINGET", "LONG_BINGET"):
            if arg not in memo:
                raise PickleRefused(f"memo entry {arg} missing")
            stack.append(memo[arg])
        # ---- the allowed globals and what they build
        elif name in ("GLOBAL", "STACK_GLOBAL"):
            if name == "GLOBAL":
                module, _, attr = arg.partition(" ")
            else:
                attr, module = pop(), pop()
            if (module, attr) not in _GLOBALS:
                raise PickleRefused(f"refusing to load global {module}.{attr}: a traj_data.pkl may only hold NumPy arrays and lists")
            stack.append(_Global(_GLOBALS[(module, attr)]))
        elif name == "REDUCE":
            args = pop()
            stack.append(_call(pop(), args))
        elif name == "BUILD":
            state = pop()
            obj = pop()
            built = _build(obj, state)
            stack.append(built)
            if built is not obj:  # an array replaces its placeholder, also where the memo holds it
                for key, value in memo.items():
                    if value is obj:
                        memo[key] = built
        else:
            # INST, OBJ, NEWOBJ(_EX), PERSID, BINPERSID, EXT1/2/4, NEXT_BUFFER, READONLY_BUFFER, ...
            raise PickleRefused(f"opcode {name} is not allowed (only containers, numbers, text and NumPy arrays)")
    raise PickleRefused("pickle has no STOP")


def load_array_pickle(data: bytes, source: str) -> object:
    """The object a pickle of plain containers and NumPy arrays holds, built without unpickling.

    Raises:
        PickleRefused (a ValueError) naming `source` for anything corrupt, truncated or not allowed.
    """
    try:
        return _interpret(data)
    except PickleRefused as error:
        raise PickleRefused(f"{source}: cannot read: {error}") from None
    except Exception as error:  # noqa: BLE001 - any parse failure of untrusted bytes is a bad file
        raise PickleRefused(f"{source}: cannot read (corrupt or not a pickle): {type(error).__name__}: {error}") from None
