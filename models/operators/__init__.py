"""Neural operators for the backstepping kernels and control laws (PyTorch).

torch is imported only inside this package and, lazily, in cosim/operators/ (training, evaluation), so
`import models` works without torch. Submodules:

- box:        the training parameter box (lambda1, lambda2, tau; L fixed) and its refusal error
- datasets:   seeded Sobol / Latin-hypercube samples of the box, kernels by the numerical solver,
              parallel, resumable generation to npz + JSON metadata
- deeponet:   KernelDeepONet (parameters -> (Kw, Kv) on any (x/L, s/L) points), MLP/DeepONet nets
- physics:    kernel PDE residuals and boundary conditions by automatic differentiation
- training:   NO / PINO / PINN training loops and evaluation
- checkpoint: versioned checkpoints (constructor arguments, normalization, box, metrics),
              loaded with torch.load(weights_only=True)
"""

from .box import PAPER_BOX, OutOfBoxError, ParameterBox  # noqa: F401  (numpy only)
