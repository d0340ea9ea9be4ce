# The paper's experiments (Martinet et al., RESULTS; docs/design.md "Studies"): both laws on the
# experiment's scenario through the whole graph, for each desired theta_x the paper tested, plus
# its Matlab simulation with 30 % noise on the sensor signal (eq. 25) on the kinematic closed loop,
# as `pbvs kinematic --scenario paper-sim --noise 0.3` runs it: 10 graph runs + 2 kinematic ones.
name: paper
base:
  scenario: paper-exp          # from (-0.253, -0.101, 1.5) m to (0, 0, 0.75) m rotated theta_x
grid:
  law: [task_function, screw]  # task_function.gain 1.5 1/s, screw.lambda 0.5 (config/pbvs.yaml)
  theta_x: [10, -10, 15, -15, -20]   # [deg]
runs:
  # S_i -> S_f of eq. 25, each component of S perturbed by up to 30 % of its magnitude (seed 0)
  - {law: task_function, scenario: paper-sim, kinematic: true, noise: 0.3, condition: noise-30%}
  - {law: screw, scenario: paper-sim, kinematic: true, noise: 0.3, condition: noise-30%}
