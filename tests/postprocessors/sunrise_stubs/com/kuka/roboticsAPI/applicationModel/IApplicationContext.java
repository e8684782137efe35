package com.kuka.roboticsAPI.applicationModel;

import com.kuka.roboticsAPI.deviceModel.LBR;

/** Stub of what getContext() returns: only the device lookup by type (generic). */
public class IApplicationContext {
    public <T extends LBR> T getDeviceFromType(Class<T> type) {
        return null;
    }
}
