//! Reaching tasks, the task distribution and the reinforcement-learning environment (single and vectorised) over any Dynamics.
