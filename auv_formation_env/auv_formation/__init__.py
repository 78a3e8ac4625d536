"""The auv_formation environment family (API layer over ``auv_formation_env.core``)."""
