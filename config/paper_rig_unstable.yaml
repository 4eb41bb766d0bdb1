# The experiment device, unstable arrangement (section 5.2, table:exppara):
# kappa ~ 140/sqrt(2) mm in Example example1; the table lists v_d2 = 7.63 N for
# v_d1 = 7.84 N. SI units; the paper's millimetres in comments.
/**:
  ros__parameters:
    geometry:
      L0: 0.285                # 285.0 mm
      b1: 0.087                # 87.0 mm
      b2: 0.005                # 5.0 mm
      d1: 0.015                # 15.0 mm (unstable case)
      d2: 0.015                # 15.0 mm (unstable case)
      l1: 0.099                # 99.0 mm
      l2: 0.099                # 99.0 mm
      r1: 0.035                # 35.0 mm
      r2: 0.035                # 35.0 mm
      s1: 0.035                # 35.0 mm
      s2: 0.035                # 35.0 mm
    # The paper gives no inertia, damping or joint range for the device: I and
    # mu are those of the numerical-simulation subsection, the joint range is
    # chosen to contain theta(0) = -5 pi/18.
    dynamics:
      inertia: 4.2e-3          # kg m^2, from the simulation subsection
      viscosity: 0.1           # from the simulation subsection
      theta_min: -1.0471975511965976    # -pi/3 rad (-60 deg), our choice
      theta_max: 1.5707963267948966     # pi/2 rad (90 deg), our choice
      penalty_epsilon: 1.0e-3  # as in eq:peq
    control:
      muscle1_tension: 7.84    # N, v_d1 of table:exppara (the weight on muscle 1)
      max_tension: 20.0        # N
    analysis:
      theta0: 0.0              # theta0 of theta01; 0 = just inside its bound
    theta_d: 0.2617993877991494   # pi/12 rad
    theta0: -0.8726646259971648   # theta(0) = -5 pi/18 rad
    omega0: 0.0                   # rad/s
