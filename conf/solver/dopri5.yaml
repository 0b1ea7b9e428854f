# torchdiffeq solver. Adaptive methods use rtol/atol; fixed-step ones need options.step_size.
# max_num_steps bounds the steps of one segment between stack recordings: a run that needs more is stiff beyond
# use (a blow-up) and ends as "diverged" instead of stalling.
defaults:
  - /schema/solver/torchdiffeq@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

method: dopri5
rtol: 1.0e-7
atol: 1.0e-9
options:
  max_num_steps: 10000
continued: true   # carry the solver across stack recordings, restart it only where the stack changed; false: every segment
compile: false    # true: each step is one compiled graph (torch.compile; needs continued: true; compiles for
                  # seconds on its first run, then a paper run is several times faster: README "Speed")
