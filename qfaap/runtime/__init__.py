"""Where and how a network runs: the device, the numeric precision, torchrun process groups, and compilation.

    device       ``auto`` / ``cpu`` / ``cuda[:N]`` for every command
    precision    fp32 or bf16 autocast of the network passes (``auto``: from the hardware, decided once)
    distributed  torchrun process groups shared by training and the AQP optimiser
    compile      ``--compile``: torch.compile of the network, opt-in
"""
