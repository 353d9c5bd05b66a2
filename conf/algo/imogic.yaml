# The stability-guaranteed search (Algorithm 1 of Khader et al.).
name: imogic
attractor_variance_floor: 1.0e-6   # floor of the attractors' MLE covariance (m^2, rad^2)
max_dof: 1.0e7                     # bound on every Wishart/Gamma dof
informative_dof: 30.0              # paper, section V-B
sharpness_dof: 20.0                # the authors' value for l_k
sharpness: 1.0                     # mean of l_k at initialisation
attractor_variance: 1.0            # uninformative init: covariance of the attractors (x I)
max_draw_rounds: 1000               # the certified sampler's cap on rounds of redraws
