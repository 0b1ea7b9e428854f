method: dopri8
rtol: 1.0e-9
atol: 1.0e-11
options: {}
