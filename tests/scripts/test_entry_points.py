import subprocess
import sys


def test_bad_config_value_is_one_line_naming_the_field():
    code = "import sys; sys.argv = ['x', '--tasks=[cook]']; from lerobot_vital.scripts.experiment import main; main()"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("lerobot-vital-experiment: error:") and "tasks: unknown task 'cook'" in last
    assert "Traceback" not in proc.stderr


def test_record_candidates_parses_its_arguments_and_names_a_bad_field(tmp_path):
    """The console script itself (not only record_candidates()) reads its flags into its config."""
    code = (
        "import sys; sys.argv = ['x', '--output_dir=" + str(tmp_path) + "', '--scorer=bad']; "
        "from lerobot_vital.scripts.record_candidates import main; main()"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("lerobot-vital-record-candidates: error:") and "scorer='bad'" in last
    assert "Traceback" not in proc.stderr


def test_train_latent_verifier_parses_its_arguments_and_names_a_bad_field(tmp_path):
    code = (
        "import sys; sys.argv = ['x', '--candidates=["
        + str(tmp_path)
        + "]', '--output_dir="
        + str(tmp_path)
        + "', '--draws=0']; from lerobot_vital.scripts.train_latent_verifier import main; main()"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("lerobot-vital-train-latent-verifier: error:") and "--draws must be >= 1" in last
    assert "Traceback" not in proc.stderr
