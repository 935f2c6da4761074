"""Machine-level helpers for the LDSI kernel (appliances/cn_camera/ldsi.py), as numba intrinsics.

Each one exists because plain numba code compiled to something measurably slower
(docs/bench_ldsi.md, "LDSI's own speed"):

- raw pointers (`words`, `record_bytes`, `load*`, `store64`): numba increments and decrements an
  array's reference count, an atomic read-modify-write and so a full memory barrier, each time an
  array is passed into an inlined helper or a record is taken from a record array; in the fan-out
  loop that was two barriers per Dlayer event. A CPointer carries no reference count.
- `mulhi`: the unsigned high word of a 64 × 64-bit product (one `mulx`), for dividing by MTR.
- `umin`: unsigned minimum as cmp + cmov in inline assembly on x86-64, because LLVM's x86 cmov
  conversion pass turns a select in a loop back into a branch, which mispredicts on event data.
- `alayer_row`: the unit rule on three adjacent Alayer units at once in 4 × 64-bit vector lanes
  (AVX2 where the host has it; LLVM lowers the same vector code to SSE2 elsewhere).

Everything here works on int64 state words laid out as ldsi.py describes ("The kernel's state").
"""
from __future__ import annotations

import platform

import llvmlite.binding as llvm
from llvmlite import ir
from numba.core import types
from numba.core.extending import intrinsic

_I8 = ir.IntType(8)
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_V4 = ir.VectorType(_I64, 4)

#: inline assembly only where it was written for; elsewhere `umin` is a plain select
X86_64 = platform.machine().lower() in ("x86_64", "amd64")
if X86_64:
    llvm.initialize_native_asmparser()  # MCJIT needs it to assemble inline asm


@intrinsic
def words(typingctx, arr):
    """The data of an int64 array as CPointer(int64): indexing it costs no reference count."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64):
        return None
    sig = types.CPointer(types.int64)(arr)

    def codegen(context, builder, sig, args):
        return context.make_array(sig.args[0])(context, builder, args[0]).data

    return sig, codegen


@intrinsic
def record_bytes(typingctx, arr):
    """The data of a (record) array as CPointer(uint8), read with the load* helpers."""
    if not isinstance(arr, types.Array):
        return None
    sig = types.CPointer(types.uint8)(arr)

    def codegen(context, builder, sig, args):
        data = context.make_array(sig.args[0])(context, builder, args[0]).data
        return builder.bitcast(data, _I8.as_pointer())

    return sig, codegen


def _loader(bits: int, doc: str):
    @intrinsic
    def load(typingctx, base, offset):
        if not isinstance(base, types.CPointer) or not isinstance(offset, types.Integer):
            return None
        sig = types.int64(base, offset)

        def codegen(context, builder, sig, args):
            ty = ir.IntType(bits)
            ptr = builder.bitcast(builder.gep(args[0], [args[1]]), ty.as_pointer())
            value = builder.load(ptr, align=1)  # records are packed: any address
            return builder.sext(value, _I64) if bits < 64 else value

        return sig, codegen

    load.__doc__ = doc
    return load


load64 = _loader(64, "The int64 at byte offset `offset` of a uint8 pointer.")
load16 = _loader(16, "The int16 at byte offset `offset`, sign-extended to int64.")
load8 = _loader(8, "The int8 at byte offset `offset`, sign-extended to int64.")


@intrinsic
def store64(typingctx, base, offset, value):
    """Store the int64 `value` at byte offset `offset` of a uint8 pointer (any alignment)."""
    if not isinstance(base, types.CPointer) or not isinstance(value, types.Integer):
        return None
    sig = types.void(base, offset, types.int64)

    def codegen(context, builder, sig, args):
        ptr = builder.bitcast(builder.gep(args[0], [args[1]]), _I64.as_pointer())
        builder.store(args[2], ptr, align=1)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def mulhi(typingctx, a, b):
    """floor(a · b / 2^64) for unsigned 64-bit a, b."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, sig, args):
        wide = ir.IntType(128)
        prod = builder.mul(builder.zext(args[0], wide), builder.zext(args[1], wide))
        return builder.trunc(builder.lshr(prod, ir.Constant(wide, 64)), _I64)

    return sig, codegen


@intrinsic
def umin(typingctx, a, b):
    """min(a, b) of unsigned 64-bit words, branch-free (see the module docstring)."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, sig, args):
        if X86_64:
            fty = ir.FunctionType(_I64, [_I64, _I64])
            # AT&T: flags of $0 − $2; if $0 > $2 (unsigned) take $2
            return builder.asm(fty, "cmpq $2, $0\n\tcmovaq $2, $0", "=r,0,r,~{flags}",
                               [args[0], args[1]], False)
        return builder.select(builder.icmp_unsigned(">", args[0], args[1]), args[1], args[0])

    return sig, codegen


@intrinsic
def lowest_bit(typingctx, x):
    """Index of the lowest set bit of a non-zero unsigned integer (one tzcnt)."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))

    return x(x), codegen


def _splat(builder, value):
    undef = ir.Constant(_V4, ir.Undefined)
    one = builder.insert_element(undef, value, ir.Constant(_I32, 0))
    return builder.shuffle_vector(one, undef, ir.Constant(ir.VectorType(_I32, 4), [0, 0, 0, 0]))


@intrinsic
def alayer_row(typingctx, st, first, at, at5, cap, m32, shift, e_left, e_mid, e_right, t_minus1,
               decrement):
    """The unit rule on the three Alayer units st[first], st[first + 1], st[first + 2], which get
    weights e_left, e_mid, e_right at time `at` (all inputs in time order: AT ≥ LT); returns
    their fire flags as bits 0..2.

    Four vector lanes are loaded and stored; the fourth word is stored back unchanged (it must
    exist: the state array has scratch after the last unit). The rule in lanes, with the table of
    the scalar path replaced by arithmetic (vector lanes cannot index a table cheaply):
    DT = min(at − LT, cap) with cap = 15 MTR; whole MTRs = (DT · m32) >> shift, exact for
    DT ≤ cap (ldsi.py, `_division`); potential = max(p − whole · decrement, 0) + e; fired when
    above t_minus1 = threshold − 1, then 0; word = at5 | potential. LT ≥ 0 always (ldsi.py), so
    the logical shift that extracts it is right.
    """
    sig = types.int64(st, first, at, at5, cap, m32, shift, e_left, e_mid, e_right, t_minus1,
                      decrement)

    def codegen(context, builder, sig, args):
        st, first, at, at5, cap, m32, shift, e0, e1, e2, tm1, dec = args
        b = builder
        ptr = b.bitcast(b.gep(st, [first]), _V4.as_pointer())
        w = b.load(ptr, align=8)
        lt = b.lshr(w, _splat(b, ir.Constant(_I64, 5)))
        dt = b.sub(_splat(b, at), lt)
        capv = _splat(b, cap)
        dt = b.select(b.icmp_signed(">", dt, capv), capv, dt)
        low = _splat(b, ir.Constant(_I64, 0xFFFFFFFF))  # 32 × 32 → 64-bit lanes (pmuludq)
        whole = b.lshr(b.mul(b.and_(dt, low), b.and_(_splat(b, m32), low)), _splat(b, shift))
        drop = b.mul(b.and_(whole, low), b.and_(_splat(b, dec), low))
        zero = ir.Constant(_V4, [0, 0, 0, 0])
        pot = b.sub(b.and_(w, _splat(b, ir.Constant(_I64, 15))), drop)
        pot = b.select(b.icmp_signed(">", pot, zero), pot, zero)
        weights = ir.Constant(_V4, ir.Undefined)
        for lane, e in enumerate((e0, e1, e2, ir.Constant(_I64, 0))):
            weights = b.insert_element(weights, e, ir.Constant(_I32, lane))
        pot = b.add(pot, weights)
        fired = b.icmp_signed(">", pot, _splat(b, tm1))
        new = b.or_(_splat(b, at5), b.select(fired, zero, pot))
        keep4 = ir.Constant(ir.VectorType(_I32, 4), [0, 1, 2, 7])  # lanes 0-2 new, 3 as read
        b.store(b.shuffle_vector(new, w, keep4), ptr, align=8)
        bits = b.zext(b.bitcast(fired, ir.IntType(4)), _I64)
        return b.and_(bits, ir.Constant(_I64, 7))

    return sig, codegen


@intrinsic
def lowest_bit_or_width(typingctx, x):
    """Index of the lowest set bit of an unsigned integer, its width (64) when it is zero."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 0))

    return x(x), codegen
