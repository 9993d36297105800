"""The GEMMs of the neural core: at the BLAS rate on the CPU, Dr.Jit's own on the GPU.

On the LLVM backend Dr.Jit's ``dr.matmul`` runs the step's shapes ((N x 64)(64 x 64) products and their
(64 x N)(N x 64) weight gradients) at 12–50 GFLOP/s depending on the machine, where the BLAS that numpy
brings runs them at the machine's sgemm rate. :func:`matmul` is a differentiable op whose forward and backward
products call that BLAS on Dr.Jit's own host memory (zero-copy: numpy views of evaluated Dr.Jit arrays, the
result written in place into a Dr.Jit array), while the elementwise work between GEMMs stays fused in Dr.Jit
kernels. On CUDA it is ``dr.matmul``. Which one runs is the backend's choice (:mod:`drskel.runtime.backend`,
``gemm``): the rule is BLAS on LLVM, Dr.Jit on CUDA, overridable for measurements.

Results do not depend on the thread count: each output element of a BLAS product is summed by one thread in
a fixed order (OpenBLAS splits M and N across threads, never K), and Dr.Jit accumulates the contributions of
the products that share a weight in the order of its AD graph.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from drskel.runtime import backend


def _host(tensor) -> np.ndarray:
    """A numpy view of an (evaluated) Dr.Jit LLVM tensor's memory."""
    return np.asarray(tensor)


def _product(a, b, transpose_a: bool, transpose_b: bool):
    """a^(T?) b^(T?) into a fresh Dr.Jit tensor, by numpy's BLAS, without copies."""
    A, B = _host(a), _host(b)
    A = A.T if transpose_a else A
    B = B.T if transpose_b else B
    out = dr.empty(type(a), (A.shape[0], B.shape[1]))
    dr.eval(out)
    np.matmul(A, B, out=_host(out))
    return out


class BlasMatmul(dr.CustomOp):
    """C = A B (or A B^T), its forward and backward products by BLAS."""

    def eval(self, a, b, transpose_b: bool, need_a: bool, need_b: bool):
        dr.eval(a, b)
        self.a, self.b, self.transpose_b, self.need = a, b, transpose_b, (need_a, need_b)
        return _product(a, b, False, transpose_b)

    def forward(self):
        da, db = self.grad_in("a"), self.grad_in("b")
        dr.eval(da, db)
        grad = _product(da, self.b, False, self.transpose_b) + _product(self.a, db, False, self.transpose_b)
        self.set_grad_out(grad)

    def backward(self):
        grad = self.grad_out()
        dr.eval(grad)
        need_a, need_b = self.need
        if need_a:  # dA = G B^T (C = A B) or G B (C = A B^T)
            self.set_grad_in("a", _product(grad, self.b, False, not self.transpose_b))
        if need_b:  # dB = A^T G (C = A B) or G^T A (C = A B^T)
            self.set_grad_in("b", _product(grad, self.a, True, False) if self.transpose_b else _product(self.a, grad, True, False))

    def name(self):
        return "BlasMatmul"


def matmul(a, b, Bt: bool = False):
    """``a @ b`` (``a @ b.T`` with ``Bt``) for 2-D tensors, differentiable, by the backend's GEMM."""
    if backend.current().gemm != "blas":
        return dr.matmul(a, b, Bt=Bt)
    need_a, need_b = dr.grad_enabled(a), dr.grad_enabled(b)
    if not (need_a or need_b):
        dr.eval(a, b)
        return _product(a, b, False, Bt)
    return dr.custom(BlasMatmul, a, b, Bt, need_a, need_b)


def column_sum(grad):
    """The column sums of an (N, n) tensor as a (1, n) row: a fixed-order reduction (BroadcastRows' gradient)."""
    if backend.current().gemm != "blas":
        # Dr.Jit's axis-0 reduction runs one sequential loop per column; its GEMM is tiled and parallel.
        return dr.matmul(dr.full(type(grad), 1.0, (1, grad.shape[0])), grad)
    dr.eval(grad)
    ones = dr.full(type(grad), 1.0, (1, grad.shape[0]))
    dr.eval(ones)
    return _product(ones, grad, False, False)
