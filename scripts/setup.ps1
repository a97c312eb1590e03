# Windows set-up: create (or reuse) the project's virtual environment and install facecast into it.
#
#     powershell -ExecutionPolicy Bypass -File scripts\setup.ps1          # facecast and its commands
#     powershell -ExecutionPolicy Bypass -File scripts\setup.ps1 -Dev     # plus the test tools
#
# Needs Python 3.11 or newer from python.org (its "py" launcher is used when present).
# Nothing else: no bash, no apt, no administrator rights. Safe to run again.
param(
    [switch]$Dev
)
$ErrorActionPreference = "Stop"

$Root = Split-Path -Parent $PSScriptRoot
$Venv = if ($env:FACECAST_VENV) { $env:FACECAST_VENV } else { Join-Path $Root ".venv" }

function Say([string]$Text) { Write-Host "facecast setup: $Text" }

# Candidate interpreters as (executable, argument list) pairs: the py launcher with each
# supported version first, then python and python3 on PATH. The Microsoft Store's
# "python" stub fails the version check and is skipped.
$Candidates = @()
if (Get-Command py -ErrorAction SilentlyContinue) {
    foreach ($v in @("3.13", "3.12", "3.11")) { $Candidates += , @("py", @("-$v")) }
}
foreach ($name in @("python", "python3")) {
    if (Get-Command $name -ErrorAction SilentlyContinue) { $Candidates += , @($name, @()) }
}
$Python = $null
foreach ($c in $Candidates) {
    $exe = $c[0]; $pre = $c[1]
    & $exe @pre -c "import sys; sys.exit(sys.version_info < (3, 11))" 2>$null | Out-Null
    if ($LASTEXITCODE -eq 0) { $Python = $c; break }
}
if ($null -eq $Python) {
    Say "facecast needs Python 3.11 or newer: install it from https://www.python.org/downloads/ (tick 'Add python.exe to PATH' or keep the 'py' launcher) and run this again"
    exit 1
}

$VenvPython = Join-Path $Venv "Scripts\python.exe"
if (-not (Test-Path $VenvPython)) {
    Say "creating virtual environment $Venv"
    $exe = $Python[0]; $pre = $Python[1]
    & $exe @pre -m venv $Venv
    if ($LASTEXITCODE -ne 0) { Say "could not create $Venv"; exit 1 }
}

$Extras = if ($Dev) { "[tracker,client,test]" } else { "[tracker,client]" }
$Hash = (Get-FileHash (Join-Path $Root "pyproject.toml") -Algorithm SHA256).Hash
$Want = "$Hash $Root $Extras"
$Stamp = Join-Path $Venv ".facecast-installed"
if (-not (Test-Path $Stamp) -or ((Get-Content $Stamp -Raw).Trim() -ne $Want)) {
    # pip's progress and warnings go to a log in the venv; only a failure shows its end.
    $Log = Join-Path $Venv "facecast-install.log"
    Say "installing facecast and its dependencies into $Venv (log: $Log)"
    & $VenvPython -m pip install --disable-pip-version-check --no-input -e "$Root$Extras" *> $Log
    if ($LASTEXITCODE -ne 0) {
        Say "installing failed; the end of ${Log}:"
        Get-Content $Log -Tail 15 | ForEach-Object { Write-Host "    $_" }
        Say "check the network or the package index (pip config list), then run this again"
        exit 1
    }
    Set-Content -Path $Stamp -Value $Want
}
# The tracker's compiled kernels: compiled now (some 20 s after an install or a change to
# them) rather than when a daemon tracks its first frame; loaded from numba's cache, this
# takes a fraction of a second.
$KernelLog = Join-Path $Venv "facecast-kernels.log"
& $VenvPython -c "from tracker_server.vision import kernels; kernels.warm()" *> $KernelLog
if ($LASTEXITCODE -ne 0) {
    Say "could not compile the tracker's kernels now (see $KernelLog); the tracker compiles them when it first runs"
}

Say "done. Run the commands from $Venv\Scripts, e.g.:"
Write-Host "    $Venv\Scripts\tracker-server.exe cameras"
Write-Host "    $Venv\Scripts\tracker-server.exe serve --source webcam:0 --vmc-out 127.0.0.1:39539"
if ($Dev) { Write-Host "    $VenvPython -m pytest -q" }
