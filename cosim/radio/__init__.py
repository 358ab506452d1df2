"""Radio models of the paper's system model (numpy, vectorised over UAVs x links); see docs/RADIO.md."""

from cosim.radio.antenna import PanelSpec, SectorAntennas
from cosim.radio.links import associate, capacity_bps, iot_sinr, noise_dbm, power_split, serving_sinr
from cosim.radio.los import SlopeMap
from cosim.radio.model import RadioModel, RadioTick
from cosim.radio.params import RadioParams
from cosim.radio.pathloss import SCENARIOS, p_los, pathloss_db, shadow_sigma_db
from cosim.radio.qos import DEFAULT_SERVICES, ServiceProcess, ServiceType, utility
from cosim.radio.sensors import SensorNetwork, aoi_step, ber_bpsk, packet_loss

__all__ = [
    "DEFAULT_SERVICES", "SCENARIOS", "PanelSpec", "RadioModel", "RadioParams", "RadioTick", "SectorAntennas",
    "SensorNetwork", "ServiceProcess", "ServiceType", "SlopeMap", "aoi_step", "associate",
    "ber_bpsk", "capacity_bps", "iot_sinr", "noise_dbm", "p_los",
    "packet_loss", "pathloss_db", "power_split", "serving_sinr", "shadow_sigma_db", "utility",
]
