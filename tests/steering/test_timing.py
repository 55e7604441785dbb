import os
import platform

from lerobot_vital.steering import timing


def test_cpu_name_reads_the_model_line_of_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel\t\t: 1\nmodel name\t: AMD EPYC 9454\n")
    assert timing.cpu_name(info) == "AMD EPYC 9454"  # not the numeric "model" line above it
    arm = tmp_path / "arm"
    arm.write_text("processor\t: 0\nBogoMIPS\t: 50.00\n\nModel\t\t: Raspberry Pi 5 Model B Rev 1.0\n")
    assert timing.cpu_name(arm) == "Raspberry Pi 5 Model B Rev 1.0"


def test_cpu_name_falls_back_without_cpuinfo(tmp_path):
    empty = tmp_path / "empty"
    empty.write_text("processor\t: 0\n")
    fallback = platform.processor() or platform.machine()
    assert timing.cpu_name(tmp_path / "missing") == fallback
    assert timing.cpu_name(empty) == fallback


def test_machine_description_names_the_cpu_cores_and_threads(monkeypatch):
    monkeypatch.setattr(timing, "cpu_name", lambda: "Test CPU 1")
    text = timing.machine_description(3)
    assert text == f"{platform.machine()} CPU (Test CPU 1, {os.cpu_count()} cores), 3 torch thread(s)"
    assert "device=" not in timing.machine_description()
    monkeypatch.setattr(timing.torch.cuda, "is_available", lambda: False)
    assert timing.machine_description(device="cuda:7").endswith(" cores), device=cuda:7")
    monkeypatch.setattr(timing.torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(timing.torch.cuda, "get_device_name", lambda d=None: f"GPU of {d}")
    assert timing.machine_description(device="cuda:7").endswith(", device=cuda:7 (GPU of cuda:7)")
