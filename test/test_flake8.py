# Copyright 2017 Open Source Robotics Foundation, Inc.
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    # ament_flake8 in a fresh process: flake8 forks a pool of checkers, and a fork of a test
    # process whose rclpy nodes left DDS threads behind can deadlock (a parallel worker runs the
    # node tests and this one in the same process).
    result = subprocess.run(
        [sys.executable, '-c', 'import sys; from ament_flake8.main import main; '
                               'sys.exit(main(argv=[]))'],
        cwd=ROOT, capture_output=True, text=True, timeout=600, start_new_session=True)
    assert result.returncode == 0, 'Found code style errors / warnings:\n' + result.stdout
