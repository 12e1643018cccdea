"""gmpc: the geometric MPC on SO(3) x R^3 (docs/gmpc.md): problem, plan, backends, controller."""
