import pytest

from torchrl_multicalf.agents.checkpoint import CheckpointError
from torchrl_multicalf.agents.components import load_component, resolve, sb3_algo

ROOT_CKPT = "shipped:control_tasks/pendulum/ppo_high_60000_steps.zip"


class TestLoadComponent:
    def test_a_checkpoint_of_this_package(self):
        c = load_component("shipped:hopper-v5/ppo.pt", env_id="Hopper-v5")
        assert (c.kind, c.name, c.file.name) == ("ppo", "PPO", "ppo.pt")

    def test_an_sb3_zip_reads_its_algorithm(self):
        c = load_component(ROOT_CKPT)
        assert (c.kind, c.name) == ("sb3", "SB3 PPO") and c.value is not None
        assert sb3_algo(resolve(ROOT_CKPT, ".")) == "ppo"

    def test_an_sb3_zip_with_its_algorithm_named(self):
        assert load_component("ppo:" + str(resolve(ROOT_CKPT, "."))).name == "SB3 PPO"

    def test_a_controller_with_and_without_a_value(self):
        with_value = load_component("controller:energy_swing_up", value="shipped:pendulum-v1/energy_value.pt")
        assert (with_value.kind, with_value.name, with_value.file) == ("controller", "EnergySwingUpController", None)
        assert load_component("controller:CartPoleSwingUpController").value is None  # to be fitted by the caller

    def test_relative_paths_start_at_root(self, tmp_path):
        (tmp_path / "td3.pt").write_bytes(resolve("shipped:hopper-v5/td3.pt", ".").read_bytes())
        assert load_component("td3.pt", root=tmp_path).file == tmp_path / "td3.pt"
        with pytest.raises(CheckpointError, match=r"component 'td3.pt': .* does not exist \(relative paths start at"):
            load_component("td3.pt", root=tmp_path / "elsewhere")

    def test_not_a_component(self, tmp_path):
        readme = tmp_path / "README.md"
        readme.write_text("# hi\n")
        with pytest.raises(CheckpointError, match=r"is not a checkpoint of this package \(a TD3/PPO .pt\), an SB3"):
            load_component(str(readme))
        fake = tmp_path / "model.zip"
        fake.write_text("not a zip")
        with pytest.raises(CheckpointError, match="is not a zip file, so not a Stable-Baselines3 model"):
            load_component(str(fake))
        with pytest.raises(CheckpointError, match="holds a fitted value, not a policy"):
            load_component("shipped:pendulum-v1/energy_value.pt")
        with pytest.raises(ValueError, match="no controller named 'pid'"):
            load_component("controller:pid")
        with pytest.raises(TypeError, match="a component is a path, an SB3 zip or 'controller:NAME'"):
            load_component("")
