"""The fitting engine: one implementation behind `fit`, `fit_batch` and `select`.

Variable projection: the colours in closed form, the solver on the rest.

The pixel model `ambient + diffuse*max(N·L, 0) + specular*spec_alpha` is linear in
the nine colours and nonlinear only in `log alpha` (and two light offsets when the
light is free). For each value of the nonlinear parameters `θ` the colours come from
a tiny non-negative least-squares solve on sums over the pixels, and the residual
`r(θ)` is what is left.

The solver never sees the per-pixel residual. A Gauss-Newton-type solver needs only
`‖r‖²`, `Jᵀr` and `JᵀJ`, and these come from sums over the pixels (`J` is Kaufman's
Jacobian `(I − P)·∂prediction/∂θ`, `P` the projection onto the colour bases). The
solver is handed the *compact residual* `r̃ = Q·[L⁻¹Jᵀr, √(‖r‖² − ‖L⁻¹Jᵀr‖²)]`
with Jacobian `J̃ = Q·[Lᵀ; 0]`, where `JᵀJ = LLᵀ` and `Q` is a fixed rotation (see
`residual._spread`): it has the same norm, gradient and Gauss-Newton matrix as
`r`, so every step is the one the solver would take on the full residual, but with
a few numbers of bookkeeping per step instead of three per pixel. Minimisers see
`‖r̃‖²`, whose gradient is `2Jᵀr`.

The data flow one way, a module each:

- `pixels`: the pixels a fit uses and their geometry, computed once per scene;
- `colour_map`: how the nine colours follow from the free ones, as traced values;
- `device`: host arrays onto the device;
- `problem`: the problem set up once per image (fixed sums, parameter layout);
- `sums`: sums over the pixels (where their rounding is decided);
- `projection`: the colours in closed form and Kaufman's reduced Jacobian;
- `evaluation`: one evaluation at the nonlinear parameters;
- `residual`: the compact residual the solver sees (and the joint residual);
- `start`: the starting exponent;
- `assessment`: standard errors, noise and the flags, with their thresholds;
- `cache`: the one bounded cache of geometry and compiled fits;
"""
