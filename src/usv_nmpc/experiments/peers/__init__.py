"""Plain acados as a user of acados_template writes it: the peer our NMPC is timed against in the same run
(`plain_acados` velocity, `plain_acados_position`, `timing`: the interleaved race and its table cells)."""
