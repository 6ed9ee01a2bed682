"""The plugin's own test: callosum's contract checker, through its pytest fixture."""


def test_one_hidden_mlp_meets_the_architecture_contract(callosum_checker):
    builder = callosum_checker("architecture", "one-hidden-mlp", {"hidden": 4})
    assert builder.config.hidden == 4
