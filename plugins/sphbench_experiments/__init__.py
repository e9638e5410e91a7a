"""Built-in experiments of the Akhunov et al. 2023 benchmark."""

__version__ = "0.1.0"

CITATION = (
    "T. Akhunov, R. Winchenbach, A. Kolb. Evaluation of particle-based SPH boundary handling approaches "
    "in computer animation. Computer Animation and Virtual Worlds 34(6), e2138, 2023"
)
