"""agents.rl split into modules with one job each; its names still import from agents.rl."""

from __future__ import annotations

import pickle
import subprocess
import sys

import pytest

import agents.agent_files
import agents.extractors
import agents.resume
import agents.rl
import agents.rl_config

PUBLIC_BEFORE_THE_SPLIT = [
    "AGENT_FORMAT", "AGENT_FORMAT_VERSION", "OBS_KINDS", "POLICY_FILE", "SHIPPED_AGENTS",
    "AgentFileError", "GraphPredictionExtractor", "KinematicsExtractor", "SB3Agent",
    "TrainAgentConfig", "convert_sb3_zip", "finalize_agent", "resume_key_path", "save_agent",
    "save_checkpoint", "space_from_json", "space_to_json", "train_agent", "trust_checkpoint",
    "verify_checkpoint",
    # not in __all__, but public-looking names of the old module
    "ALGOS", "CHECKPOINT_FILE", "CHECKPOINT_RECORD", "CONFIG_FILE", "LEGACY_MODEL_FILE",
    "REPLAY_BUFFER_FILE", "RESUME_FORMAT", "RESUME_FORMAT_VERSION", "STATE_DIR_ENV",
    "TRAIN_ENV_ID", "load_shipped", "plot_training_curve", "policy_kwargs", "training_curve",
]  # fmt: skip


def test_agents_rl_keeps_every_name_it_had() -> None:
    assert set(agents.rl.__all__) <= set(PUBLIC_BEFORE_THE_SPLIT)
    for name in PUBLIC_BEFORE_THE_SPLIT:
        assert hasattr(agents.rl, name), name
    homes = (agents.extractors, agents.rl_config, agents.agent_files, agents.resume)
    for module in homes:
        for name in module.__all__:
            if hasattr(agents.rl, name):
                assert getattr(agents.rl, name) is getattr(module, name), name


def test_a_pickle_naming_the_old_module_still_resolves() -> None:
    # SB3 resume checkpoints written before the split name agents.rl.GraphPredictionExtractor
    old_reference = pickle.dumps(agents.rl.GraphPredictionExtractor)
    assert pickle.loads(old_reference) is agents.extractors.GraphPredictionExtractor
    legacy = b"cagents.rl\nGraphPredictionExtractor\n."  # a GLOBAL opcode: module, name
    assert pickle.loads(legacy) is agents.extractors.GraphPredictionExtractor


def test_the_run_config_and_the_cli_parser_import_no_sb3() -> None:
    code = (
        "import sys; import agents.rl_config; from scalenet_sim.cli import build_parser; "
        "build_parser(); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('stable_baselines3', 'highway_env')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_a_shipped_agent_is_found_by_its_directory_name() -> None:
    assert agents.rl.load_shipped("ppo").name == "ppo"
    shipped = r"no shipped agent named 'nope'; shipped agents: .*dqn-pred-highway"
    with pytest.raises(KeyError, match=shipped):
        agents.rl.load_shipped("nope")
