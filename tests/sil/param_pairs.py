"""Which control-model (observer) parameter corresponds to which plant parameter."""

PAIRS = (
    ("C_in", "c_in"),
    ("C_ex", "c_ex"),
    ("m_MP", "mass_mp"),
    ("m_FP", "mass_fp"),
    ("V1_dead", "v1_dead"),
    ("V2_dead", "v2_dead"),
)


def shared_parameter_pairs(model, plant):
    return [(f"{m}/{p}", getattr(model, m), getattr(plant, p)) for m, p in PAIRS]
