"""The machine record beside every result: the CPU named closely enough to tell two generations apart."""

from membot.machine import cpu_name

TWO_CPUS = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC

processor\t: 1
cpu family\t: 25
model\t\t: 1
model name\t: Other
"""


def test_cpu_name_has_family_and_model_of_the_first_processor():
    assert cpu_name(TWO_CPUS) == "AMD EPYC (family 26, model 2)"


def test_cpu_name_without_family_is_the_model_name():
    assert cpu_name("processor\t: 0\nmodel name\t: Some ARM core\n") == "Some ARM core"
