# mock_hardware: emulated boards (config/hardware.yaml) and the simulated 3D scanner.
# The simulated robot that the scanner sees is the deformation predictor's model with
# perturbed parameters (so an achieved error in simulation is not the planner's own model).
# These perturbations are assumptions: the real robot's deviations are not in the paper.
mock_hardware:
  ros__parameters:
    seed: 0
    scanner.enabled: true
    scanner.seed: 0                              # seed of scan sampling, holes and random pose
    simulated_robot.build_on_start: true         # build while the drivers come up
    simulated_robot.fidelity: fem_pass           # predictor level of the simulated robot (the shell skin settling from its last state; reference takes minutes)
    simulated_robot.newton_iterations: 30        # fem_pass: Newton iterations the skin settles from its last state (the Laplacian start the first time)
    simulated_robot.push_dir_sigma_rad: 0.035    # mount direction tilt, std [rad] (2 deg)
    simulated_robot.backlash_m: 0.0002           # joint position offset, max [m]
    simulated_robot.lambda_over_mu_scale: 1.3    # silicones' lambda/mu differ from the model's
    simulated_robot.seed: 7
