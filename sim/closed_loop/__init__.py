"""The closed loop: the ego's route (`ego`), gap / TTC (`safety`), the predictive planner (`planner`) and the gymnasium env (`env`)."""
