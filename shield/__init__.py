"""cavshield.shield: a standalone, formally proven safety shield for lane-behaviour planning.

numpy only at import; casadi / OSQP are imported only inside the MPC module. Imports nothing from
env/, planner/, perception/, and never torch.
"""
