# Numerical simulation, unstable case (section 5.1, fig:sim2):
# b_i = 20 mm, d_i = 30 mm, ell_i = 30 mm, r_i = 15 mm, s_i = 25 mm, L0 = 70 mm.
# SI units; the paper's millimetres in comments.
/**:
  ros__parameters:
    geometry:
      L0: 0.070                # 70 mm
      b1: 0.020                # 20 mm
      b2: 0.020                # 20 mm
      d1: 0.030                # 30 mm
      d2: 0.030                # 30 mm
      l1: 0.030                # 30 mm
      l2: 0.030                # 30 mm
      r1: 0.015                # 15 mm
      r2: 0.015                # 15 mm
      s1: 0.025                # 25 mm
      s2: 0.025                # 25 mm
    dynamics:
      inertia: 4.2e-3          # I = 4.2e-3 kg m^2 (section 5.1)
      viscosity: 0.1           # mu = 0.1 (section 5.1)
      theta_min: -0.017453292519943295  # -pi/180 rad
      theta_max: 0.7155849933176751     # 41 pi/180 rad
      penalty_epsilon: 1.0e-3  # epsilon = 1/1000 of eq:peq
    control:
      # The paper does not give the simulation's scale k; we use the
      # experiment's 7.84 N on muscle 1 (table:exppara).
      muscle1_tension: 7.84    # N
      max_tension: 20.0        # N
    analysis:
      theta0: 0.0              # theta0 of theta01; 0 = just inside its bound
    theta_d: 0.2617993877991494   # pi/12 rad
    theta0: 0.17453292519943295   # theta(0) = pi/18 rad
    omega0: 0.0                   # rad/s
