"""The GEMMs of the neural core: at the BLAS rate on the CPU, Dr.Jit's own on the GPU.

On the LLVM backend Dr.Jit's ``dr.matmul`` runs the step's shapes ((N x 64)(64 x 64) products and their
(64 x N)(N x 64) weight gradients) at 12–50 GFLOP/s depending on the machine, where the BLAS that numpy
brings runs them at the machine's sgemm rate. :func:`matmul` is a differentiable op whose forward and backward
products call that BLAS on Dr.Jit's own host memory (zero-copy: numpy views of evaluated Dr.Jit arrays, the
result written in place into a Dr.Jit array), while the elementwise work between GEMMs stays fused in Dr.Jit
kernels. Which one runs is the backend's choice (:mod:`drskel.runtime.backend`, ``gemm``): ``blas`` or ``drjit``
for every product, or ``auto`` (the default; on CUDA it is ``drjit``), which on the LLVM backend runs a product on
BLAS when its long side (the rows of a tall product, the shared dimension of a weight gradient, the points of a
column sum) reaches :data:`BLAS_FROM`, on ``dr.matmul`` below: the choice depends on shapes only, so a seed gives
the same weights at any thread count.

Threads: BLAS itself runs on one thread, and drskel splits a product into blocks run by a small pool of Python
threads (numpy releases the GIL): a tall product into an even number of equal row blocks, a weight gradient (a
short, wide output with a long inner dimension K) into an even number of equal K-chunks whose partial products
are summed in chunk order, both fixed by the shape (:func:`_edges`). So results do not depend on the thread count
(the blocks, not the threads, fix the order of every sum), and waiting threads sleep instead of spinning:
OpenBLAS's own threads busy-wait between products, which under shared cores made a 2-thread step 10x slower.
Dr.Jit's own worker threads poll for work for a while after each kernel, so they are stopped while the blocks run
(:func:`_dr_workers_parked`); a backward's two products share one such region. Small products run whole on the
calling thread (:data:`SERIAL_BELOW`). A hidden layer's bias row is added block by block (:func:`affine`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import threading

import drjit as dr
import numpy as np

from drskel.runtime import backend

#: Floating-point operations of the BLAS products run so far (2 m k n each): benchmarks read it per step.
flops = 0


def _host(tensor) -> np.ndarray:
    """A numpy view of an (evaluated) Dr.Jit LLVM tensor's memory."""
    return np.asarray(tensor)


#: ``auto``: the long side from which a product runs on BLAS. Below it (the default fits' 2048-point batches)
#: ``dr.matmul`` is faster on two threads, where the per-product cost of calling BLAS from Python, handing blocks
#: to a helper thread and parking Dr.Jit's workers is not repaid; from 4096 points BLAS is faster on one and two
#: threads (docs/benchmarks.md, "Training step").
BLAS_FROM = 3072


def on_blas(long_side: int) -> bool:
    """Whether a product whose long side is ``long_side`` runs on BLAS under the backend's ``gemm`` choice."""
    choice = backend.current().gemm
    return choice == "blas" or (choice == "auto" and long_side >= BLAS_FROM)


#: Rows per block of a tall product, about (products of fewer rows run whole).
ROW_BLOCK = 2048
#: Inner-dimension chunk of a weight gradient, about: fixed by the shape, so that the sum's order is the same at
#: any thread count.
K_CHUNK = 8192


def _edges(length: int, piece: int) -> list[int]:
    """Edges of an even number of equal pieces (multiples of 16) of at most about ``piece``: two from ``piece`` on,
    so that two threads share any split product evenly (a third, short block had left one idle). Depends on the
    length only, never on the thread count."""
    count = 2 * -(-length // (2 * piece))  # ceil(length / (2 piece)) pairs
    size = -(-length // count)  # ceil(length / count) ...
    size = -(-size // 16) * 16  # ... rounded up to a multiple of 16
    return [*range(0, length, size), length]


_POOL: concurrent.futures.ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _pool(workers: int) -> concurrent.futures.ThreadPoolExecutor:
    """The helper threads of the products (``workers`` = the backend's threads - 1; rebuilt only when that changes)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL._max_workers != workers:
            if _POOL is not None:
                _POOL.shutdown(wait=True)
            _POOL = concurrent.futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="drskel-gemm")
        return _POOL


def _run(tasks, threads: int) -> None:
    """Run the blocks on ``threads`` threads, the calling one included (each takes the next block when free)."""
    helpers = min(threads, len(tasks)) - 1
    if helpers <= 0:
        for task in tasks:
            task()
        return
    queue, lock = iter(tasks), threading.Lock()

    def work():
        while True:
            with lock:
                task = next(queue, None)
            if task is None:
                return
            task()

    pool = _pool(threads - 1)
    futures = [pool.submit(work) for _ in range(helpers)]
    work()
    for future in futures:
        future.result()


@contextlib.contextmanager
def _dr_workers_parked():
    """Dr.Jit's LLVM worker threads stopped while the BLAS blocks run, restarted after.

    A worker polls for new work some 500 000 times (tens of milliseconds) after each kernel before it sleeps,
    and drskel's GEMMs follow kernels at once: on two cores the polling worker took a core from the BLAS blocks
    (and slowed a product run whole on the other core), so that a 2-thread step's products ran no faster than on
    one thread. Stopping and restarting it costs ~50 microseconds (8 ms of a 16k-point 2-thread step's 164
    products, measured on an AMD EPYC); the inputs are evaluated by then, so no kernel is in flight. Results do
    not change. Dr.Jit's thread count is global: one fit per process at a time.
    """
    threads = dr.thread_count()
    if threads <= 1:  # no worker: the calling thread runs the kernels
        yield
        return
    dr.set_thread_count(1)
    try:
        yield
    finally:
        dr.set_thread_count(threads)


#: Products of fewer multiply-adds run whole on the calling thread, Dr.Jit's workers left running: waking a
#: helper and parking the workers (~70 us together) cost more than a second core saves on them (the first
#: layer's K = 3 products, the column sums). Which thread runs a block changes no bit.
SERIAL_BELOW = 1 << 23


def _blas(A: np.ndarray, B: np.ndarray, out: np.ndarray, threads: int, bias: np.ndarray | None = None) -> None:
    """out = A B (+ bias, a row added to every row) on ``threads`` threads, the blocking independent of ``threads``."""
    _blas_all([(A, B, out, bias)], threads)


def _blas_all(products: list, threads: int) -> None:
    """Independent host products ``(A, B, out, bias)`` in one parallel region (see :func:`_products`)."""
    tasks, finishes, multiply_adds = [], [], 0
    for A, B, out, bias in products:
        pieces, finish = _blocks(A, B, out, bias)
        tasks += pieces
        finishes += [finish] if finish is not None else []
        multiply_adds += A.shape[0] * A.shape[1] * B.shape[1]
    _execute(tasks, multiply_adds, threads)
    for finish in finishes:
        finish()


def _execute(tasks: list, multiply_adds: int, threads: int) -> None:
    """Run a product's pieces: on the calling thread when small or unsplit, else on ``threads`` threads with
    Dr.Jit's workers parked."""
    if threads <= 1 or len(tasks) < 2 or multiply_adds < SERIAL_BELOW:
        for task in tasks:
            task()
    else:
        with _dr_workers_parked():
            _run(tasks, threads)


def _blocks(A: np.ndarray, B: np.ndarray, out: np.ndarray, bias: np.ndarray | None):
    """The product's pieces, run in any order or concurrently, and what completes it after them: row blocks of a
    tall product; K-chunks of a short wide one, then their sum in chunk order; or the whole."""
    m, k = A.shape

    def rows(lo, hi):
        np.matmul(A[lo:hi], B, out=out[lo:hi])
        if bias is not None:  # while the block is in cache
            np.add(out[lo:hi], bias, out=out[lo:hi])

    if m >= ROW_BLOCK:
        edges = _edges(m, ROW_BLOCK)
        return [lambda lo=lo, hi=hi: rows(lo, hi) for lo, hi in zip(edges[:-1], edges[1:])], None
    if 2 * k >= K_CHUNK:
        edges = _edges(k, K_CHUNK)
        partials = np.empty((len(edges) - 1, *out.shape), out.dtype)

        def chunk(i, lo, hi):
            np.matmul(A[:, lo:hi], B[lo:hi], out=partials[i])

        def total():
            np.sum(partials, axis=0, out=out)
            if bias is not None:
                np.add(out, bias, out=out)

        return [lambda i=i, lo=lo, hi=hi: chunk(i, lo, hi) for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))], total
    return [lambda: rows(0, m)], None


def _product(a, b, transpose_a: bool, transpose_b: bool, bias=None):
    """a^(T?) b^(T?) (+ a (1, n) bias row) into a fresh Dr.Jit tensor, by numpy's BLAS, without copies."""
    return _products([(a, b, transpose_a, transpose_b, bias)])[0]


def _products(specs: list) -> list:
    """Several independent products ``(a, b, transpose_a, transpose_b, bias)`` in one parallel region: their
    pieces share the threads (better balanced) and Dr.Jit's workers are parked once. Each product's blocks are
    those it has alone, so the results are the same bits."""
    global flops
    outs, host = [], []
    for a, b, transpose_a, transpose_b, bias in specs:
        A, B = _host(a), _host(b)
        A = A.T if transpose_a else A
        B = B.T if transpose_b else B
        out = dr.empty(type(a), (A.shape[0], B.shape[1]))
        if bias is not None:
            dr.eval(bias)
        dr.eval(out)
        outs.append(out)
        host.append((A, B, _host(out), None if bias is None else _host(bias)))
        flops += 2 * A.shape[0] * A.shape[1] * B.shape[1]
    _blas_all(host, backend.current().threads)
    return outs


class BlasMatmul(dr.CustomOp):
    """C = A B (or A B^T), its forward and backward products by BLAS."""

    def eval(self, a, b, transpose_b: bool, need_a: bool, need_b: bool):
        self._keep(a, b, transpose_b, need_a, need_b)
        return _product(a, b, False, transpose_b)

    def _keep(self, a, b, transpose_b: bool, need_a: bool, need_b: bool) -> None:
        """The (evaluated) inputs and what the derivative passes need of them."""
        dr.eval(a, b)
        self.a, self.b, self.transpose_b, self.need = a, b, transpose_b, (need_a, need_b)

    def forward(self):
        self.set_grad_out(self._tangent())

    def _tangent(self):
        """dC = dA B^(T) + A dB^(T), both products in one parallel region."""
        da, db = self.grad_in("a"), self.grad_in("b")
        dr.eval(da, db)
        one, two = _products([(da, self.b, False, self.transpose_b, None), (self.a, db, False, self.transpose_b, None)])
        return one + two

    def backward(self):
        grad = self.grad_out()
        dr.eval(grad)
        specs = self._gradient_products(grad)
        for name, value in zip(specs, _products(list(specs.values()))):  # one parallel region
            self.set_grad_in(name, value)

    def _gradient_products(self, grad) -> dict:
        """The backward's products by input name."""
        need_a, need_b = self.need
        specs = {}
        if need_a:  # dA = G B^T (C = A B) or G B (C = A B^T)
            specs["a"] = (grad, self.b, False, not self.transpose_b, None)
        if need_b:  # dB = A^T G (C = A B) or G^T A (C = A B^T)
            specs["b"] = (grad, self.a, True, False, None) if self.transpose_b else (self.a, grad, True, False, None)
        return specs

    def name(self):
        return "BlasMatmul"


class BlasAffine(BlasMatmul):
    """C = A B^T + 1 bias for a (1, n) bias row: the product by BLAS, the row added on the host.

    Broadcasting the row in a Dr.Jit kernel is a gather per element, which doubled the cost of the SIREN
    activation kernel that reads it (16k x 64: 1.2 -> 2.6 ms on one thread); numpy adds it to each block of
    the product while the block is in cache. Same additions, same bits; the row's gradient is :func:`column_sum`, as for :func:`broadcast_rows`.
    """

    def eval(self, a, b, bias, need_a: bool, need_b: bool, need_bias: bool):
        self._keep(a, b, True, need_a, need_b)
        self.need_bias = need_bias
        return _product(a, b, False, True, bias)

    def forward(self):
        tangent = self._tangent()
        self.set_grad_out(tangent + broadcast_rows(self.grad_in("bias"), tangent.shape[0]))

    def _gradient_products(self, grad) -> dict:
        specs = super()._gradient_products(grad)
        if self.need_bias:  # in the same region
            specs["bias"] = _column_sum_product(grad)
        return specs

    def name(self):
        return "BlasAffine"


def matmul(a, b, Bt: bool = False):
    """``a @ b`` (``a @ b.T`` with ``Bt``) for 2-D tensors, differentiable, by the backend's GEMM."""
    if not on_blas(a.shape[0]):
        return dr.matmul(a, b, Bt=Bt)
    need_a, need_b = dr.grad_enabled(a), dr.grad_enabled(b)
    if not (need_a or need_b):
        dr.eval(a, b)
        return _product(a, b, False, Bt)
    return dr.custom(BlasMatmul, a, b, Bt, need_a, need_b)


def column_sum(grad):
    """The column sums of an (N, n) tensor as a (1, n) row: a fixed-order reduction (BroadcastRows' gradient)."""
    if not on_blas(grad.shape[0]):
        # Dr.Jit's axis-0 reduction runs one sequential loop per column; its GEMM is tiled and parallel.
        return dr.matmul(dr.full(type(grad), 1.0, (1, grad.shape[0])), grad)
    dr.eval(grad)
    return _product(*_column_sum_product(grad))


def _column_sum_product(grad) -> tuple:
    """The BLAS product ``(ones, grad, ...)`` of :func:`_products` that gives the column sums of ``grad``."""
    ones = dr.full(type(grad), 1.0, (1, grad.shape[0]))
    dr.eval(ones)
    return ones, grad, False, False, None


def affine(a, b, bias):
    """``a @ b.T + bias`` for 2-D tensors and a (1, n) bias row, differentiable, by the backend's GEMM."""
    if not on_blas(a.shape[0]):
        return dr.matmul(a, b, Bt=True) + broadcast_rows(bias, a.shape[0])
    need = dr.grad_enabled(a), dr.grad_enabled(b), dr.grad_enabled(bias)
    if not any(need):
        dr.eval(a, b)
        return _product(a, b, False, True, bias)
    return dr.custom(BlasAffine, a, b, bias, *need)


class BroadcastRows(dr.CustomOp):
    """A (1, n) parameter row repeated ``count`` times, with a deterministic gradient.

    Broadcasting by arithmetic is a gather whose gradient is an atomic scatter-add summed in a
    thread-dependent order (the same seed would give different weights at 2 threads); here the
    gradient is a column sum in a fixed order (:func:`column_sum`).
    """

    def eval(self, row, count):
        width = row.shape[1]
        index = dr.arange(dr.uint32_array_t(type(row.array)), count * width) % width
        return type(row)(dr.gather(type(row.array), row.array, index), (count, width))

    def forward(self):
        self.set_grad_out(self.eval(self.grad_in("row"), self.grad_out().shape[0]))

    def backward(self):
        self.set_grad_in("row", column_sum(self.grad_out()))

    def name(self):
        return "BroadcastRows"


def broadcast_rows(row, count: int):
    """``row`` (1, n) as an (count, n) tensor with a deterministic gradient (:class:`BroadcastRows`)."""
    return dr.custom(BroadcastRows, row, count)
