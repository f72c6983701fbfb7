//! Numeric kernels shared by pcm's networks: dense matrix products over faer and the Adam optimiser.
