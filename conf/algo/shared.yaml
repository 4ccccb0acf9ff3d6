# @package _global_
# Learning scheme (paper Section 3 / 4.3); choose with algo=shared.
# Each vehicle learns locally; the coordinator distils a group policy by advantage-weighted
# regression (paper Eqs. reg_disc/reg_cont) and vehicles regularise towards it (Eq. agent).
algo: shared
