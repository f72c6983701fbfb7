//! Gaussian MLP policy with hand-written backprop and R-operator, linear baseline, REINFORCE, TRPO with conjugate gradients, MAML.
