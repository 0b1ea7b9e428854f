# The probe of experiment=linear_optimal: two sines per channel, four distinct frequencies around the closed-loop
# poles (1.3, 3 rad/s), so x keeps turning in the plane and w = phi' g u_hat (quadratic in x) is PE while the critic
# learns; off from 40 s (a stack recording time), after which the state decays to the goal under the learned policy.
defaults:
  - sines
  - _self_

amplitudes: [[0.5, 0.5], [0.5, 0.5]]
frequencies: [[1.1, 2.9], [1.7, 3.7]]   # rad/s
t_off: 40.0          # s
