# torchdiffeq solver. Adaptive methods use rtol/atol; fixed-step ones need options.step_size.
method: dopri5
rtol: 1.0e-7
atol: 1.0e-9
options: {}
