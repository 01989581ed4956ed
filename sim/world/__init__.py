"""Worlds: the SUMO world through libsumo (`sumo`), highway-env as a second world (`highway`), and the HD map read from a SUMO net (`sumo_map`)."""
